"""The panels of the dashboard's page, each with setup / sync / frame / update / teardown (:mod:`ui.panels.base`).

:class:`ui.dashboard.Dashboard` wires them: the Run folder
(:mod:`~ui.panels.run`), the setting controls (:mod:`~ui.panels.controls`),
a comparison controller's own constants (:mod:`~ui.panels.comparison`),
the presets (:mod:`~ui.panels.presets`), the Plots, Metrics, Theory, Runs and
Concepts tabs (:mod:`~ui.panels.plots`, :mod:`~ui.panels.metrics`,
:mod:`~ui.panels.theory`, :mod:`~ui.panels.runs`, :mod:`~ui.panels.concepts`)
and the 3D scene (:mod:`~ui.panels.scene`).
"""

from .base import Panel, PanelContext
from .comparison import ComparisonPanel
from .concepts import ConceptsPanel
from .controls import ControlsPanel
from .metrics import MetricsPanel
from .plots import PlotsPanel
from .presets import PresetsPanel
from .run import RunPanel
from .runs import RunsPanel
from .scene import ScenePanel
from .theory import TheoryPanel

__all__ = [
    "Panel",
    "PanelContext",
    "RunPanel",
    "ControlsPanel",
    "ComparisonPanel",
    "PresetsPanel",
    "PlotsPanel",
    "MetricsPanel",
    "TheoryPanel",
    "ScenePanel",
    "RunsPanel",
    "ConceptsPanel",
]
