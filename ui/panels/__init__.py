"""The panels of the dashboard's page, each with setup / sync / frame / update / teardown (:mod:`ui.panels.base`).

:class:`ui.dashboard.Dashboard` wires them: the Run folder
(:mod:`~ui.panels.run`), the setting controls (:mod:`~ui.panels.controls`),
the presets (:mod:`~ui.panels.presets`), the Plots, Metrics and Theory tabs
(:mod:`~ui.panels.plots`, :mod:`~ui.panels.metrics`, :mod:`~ui.panels.theory`)
and the 3D scene (:mod:`~ui.panels.scene`).
"""

from .base import Panel, PanelContext
from .controls import ControlsPanel
from .metrics import MetricsPanel
from .plots import PlotsPanel
from .presets import PresetsPanel
from .run import RunPanel
from .scene import ScenePanel
from .theory import TheoryPanel

__all__ = [
    "Panel",
    "PanelContext",
    "RunPanel",
    "ControlsPanel",
    "PresetsPanel",
    "PlotsPanel",
    "MetricsPanel",
    "TheoryPanel",
    "ScenePanel",
]
