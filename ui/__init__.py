"""Browser dashboard: the viser page over a live PETC run (``server.live.session``).

:class:`Dashboard` (``ui.dashboard``) wires the page's panels (``ui.panels``):
the run controls, the controls generated from the preset schema
(``ui._controls``), the presets, the live plots (``ui._plots``), the metrics,
the theory and the 3D scene (``ui._scene``, the only module using mjviser),
into a viser server that ``ui.app`` owns.
"""

from .dashboard import Dashboard as Dashboard

__all__ = ["Dashboard"]
