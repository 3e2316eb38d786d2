"""Browser dashboard: the viser page over a live PETC run (``server.live.session``).

:class:`Dashboard` (``ui.dashboard``) builds the 3D scene (``ui._scene``, the
only module using mjviser), the controls generated from the preset schema
(``ui._controls``) and the live plots (``ui._plots``) into a viser server that
``ui.app`` owns.
"""

from .dashboard import Dashboard as Dashboard

__all__ = ["Dashboard"]
