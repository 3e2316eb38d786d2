"""The Tune tab: a background study of the configured settings, its front as it grows, and a point loaded into the arm.

The study is a :class:`server.studies.tune.TuneJob` (the same one ``POST
/api/tune`` drives): optuna's NSGA-II over the fields ticked here, each trial
a closed-loop run of the configured preset on niced worker processes, so
that the live arm keeps real time. The picture is the study's ``pareto.png``
redrawn after each round; the front's points are listed sorted along the
first objective, and "Load point" loads one as a new run and pins the run it
replaces as A, so that the Runs tab's A/B table shows the two side by side.
"""

from __future__ import annotations

from typing import Any

import viser

from server.live.session import Snapshot
from server.schema.paths import field_meta
from server.studies.tune import DEFAULT_FIELDS, TuneError, TuneJob

from .base import Panel, PanelContext
from .runs import pin_note

__all__ = ["TunePanel", "OBJECTIVE_CHOICES", "FIELD_LABELS", "TRIALS_RANGE", "point_label"]

FIELD_LABELS = {
    p: {"trigger.h": "h (whole multiples of dt)", "controller.K": "K (one scale of all joints)"}.get(p, field_meta(p).name)
    for p in DEFAULT_FIELDS
}
"""The checkboxes of the searched fields (:data:`server.studies.tune.DEFAULT_FIELDS`)."""

OBJECTIVE_CHOICES = (
    "transmission, rmse",
    "transmission, rmse_dq",
    "transmission, energy",
    "transmission, settle",
    "iet, rmse",
    "energy, rmse",
)
"""The pairs of objectives offered (``server.studies.tune.OBJECTIVES`` by name)."""

TRIALS_RANGE = (2, 5000)

_NO_POINT = "(no feasible point yet)"


def point_label(p: dict[str, Any], objectives: list[str]) -> str:
    """A front point in the list: ``#17 · transmission 5.21 · rmse 0.0271``."""
    return " · ".join([f"#{p['number']}", *(f"{o} {p[o]:.4g}" for o in objectives)])


class TunePanel(Panel):
    """The "Tune" tab of the side panel.

    Attributes:
        field_boxes: Path -> checkbox of each searchable field.
        objectives, trials, seed: The study's settings.
        start_btn, stop_btn: Start a study, stop it (what finished is kept).
        status_md, progress: The state and progress.
        image: The front (the study's figure), after the first round.
        point: The front's points, sorted along the first objective.
        load_btn: Load the chosen point as a new run, pinning the run it replaces as A.
    """

    name = "tune"

    def __init__(self, ctx: PanelContext, side: viser.PanelHandle, job: TuneJob, *, period_s: float = 0.5) -> None:
        super().__init__(ctx)
        self._side = side
        self.job = job
        self.period_s = period_s
        self._shown = -1
        self._points: dict[str, int] = {}

    def setup(self, gui: viser.GuiApi, snap: Snapshot) -> None:
        with self._keep(self._side.add_tab("Tune")):
            gui.add_markdown(
                "Search the gains for the trade-off between **transmissions** and **tracking error**, "
                f"every run kept within the limits after T, with no barrier breach. The study runs on "
                f"{self.job.jobs} background worker{'s' if self.job.jobs != 1 else ''}; the arm keeps real time."
            )
            with gui.add_folder("Fields searched", expand_by_default=False):
                self.field_boxes = {
                    p: gui.add_checkbox(FIELD_LABELS[p], True, hint=f"Search {p} over its allowed range") for p in DEFAULT_FIELDS
                }
            self.objectives = gui.add_dropdown(
                "objectives", OBJECTIVE_CHOICES, initial_value=OBJECTIVE_CHOICES[0], hint="Both minimized (iet: maximized)"
            )
            self.trials = gui.add_number(
                "trials", 100, min=TRIALS_RANGE[0], max=TRIALS_RANGE[1], step=1, hint="Closed-loop runs in the study (2-5000)"
            )
            self.seed = gui.add_number("seed", 0, min=0, max=2**32 - 1, step=1, hint="The same seed gives the same trials")
            self.start_btn = gui.add_button("Start study", icon=viser.Icon.PLAYER_PLAY, hint="Tune the configured settings")
            self.stop_btn = gui.add_button("Stop study", icon=viser.Icon.PLAYER_STOP, disabled=True, hint="What finished is kept")
            self.progress = gui.add_progress_bar(0.0, visible=False)
            self.status_md = gui.add_markdown("_No study yet._")
            self.image = gui.add_image(_blank(), label="front", visible=False)
            self.point = gui.add_dropdown(
                "front point", (_NO_POINT,), initial_value=_NO_POINT, hint="Sorted along the first objective"
            )
            self.load_btn = gui.add_button(
                "Load point (pins this run as A)",
                disabled=True,
                hint="Run the chosen point's settings as a new run; a run you pinned stays A, else the run it replaces is pinned as A (Runs tab)",
            )
        self.start_btn.on_click(lambda ev: self.start(client=ev.client))
        self.stop_btn.on_click(lambda ev: self.stop())
        self.load_btn.on_click(lambda ev: self.load_selected(client=ev.client))

    # -- actions (tests call them too) ---------------------------------------------------------

    def start(self, *, client: viser.ClientHandle | None = None) -> bool:
        """Start a study of the configured settings with the tab's choices; a refusal is shown. Returns whether it started."""
        fields = [p for p, box in self.field_boxes.items() if box.value]
        try:
            trials = self.trials.value
            if not (
                isinstance(trials, (int, float)) and float(trials).is_integer() and TRIALS_RANGE[0] <= trials <= TRIALS_RANGE[1]
            ):
                raise TuneError(f"trials = {trials!r}: allowed: a whole number in [{TRIALS_RANGE[0]}, {TRIALS_RANGE[1]}]")
            seed = self.seed.value
            if not (isinstance(seed, (int, float)) and float(seed).is_integer() and 0 <= seed <= 2**32 - 1):
                raise TuneError(f"seed = {seed!r}: allowed: a whole number in [0, 4294967295]")
            if not fields:
                raise TuneError("no field is ticked: tick at least one under Fields searched")
            cfg = self.job.configure(
                self.ctx.session.configured,
                fields=fields,
                objectives=self.objectives.value,
                trials=int(trials),
                seed=int(seed),
            )
            self.job.start(cfg)
        except TuneError as e:
            self.ctx.refuse(e, client)
            return False
        self.ctx.clear_error()
        self.ctx.notify("Tune", f"Study of {cfg.preset.name} started: {cfg.trials} trials, in {cfg.out}", client)
        self._refresh()
        return True

    def stop(self) -> None:
        self.job.stop()
        self._refresh()

    def load_selected(self, *, client: viser.ClientHandle | None = None) -> int | None:
        """Load the chosen front point as a new run and pin the replaced run as A; returns the trial number."""
        number = self._points.get(self.point.value)
        if number is None:
            self.ctx.notify("Tune", "No point chosen: the front has no feasible point yet.", client, color="yellow")
            return None
        try:
            preset = self.job.preset_of(number)
            before = self.ctx.session.pinned()
            pinned = self.ctx.session.load_and_pin(preset)
        except (TuneError, ValueError) as e:
            self.ctx.refuse(e, client)
            return None
        a = pin_note(self.ctx.session.pinned(), kept=before is not None and before.run_id == pinned)
        self.ctx.notify("Loaded", f"trial {number} ({preset.name}) runs now; {a}.", client)
        return number

    # -- drawing ----------------------------------------------------------------------------------

    def update(self, snap: Snapshot) -> None:
        self._refresh()

    def _refresh(self) -> None:
        job = self.job
        st = job.status()
        running = st["state"] in ("running", "stopping")
        if self.start_btn.disabled != running:
            self.start_btn.disabled = running
        if self.stop_btn.disabled == running:
            self.stop_btn.disabled = not running
        frac = st["done"] / st["total"] if st["total"] else 0.0
        if running or st["state"] != "idle":
            if not self.progress.visible:
                self.progress.visible = True
            if abs(self.progress.value - 100 * frac) > 0.05:
                self.progress.value = 100 * frac
        if job.version == self._shown and not running:
            return
        md = status_markdown(st)
        if md != self.status_md.content:
            self.status_md.content = md
        if job.version == self._shown:
            return
        self._shown = job.version
        img = job.image()
        if img is not None:
            self.image.image = img
            if not self.image.visible:
                self.image.visible = True
        labels = {point_label(p, st["objectives"]): p["number"] for p in st["front"]}
        options = tuple(labels) or (_NO_POINT,)
        if tuple(self.point.options) != options:
            value = self.point.value
            self.point.options = options
            self.point.value = value if value in options else options[0]
        self._points = labels
        self.load_btn.disabled = not labels


def status_markdown(st: dict[str, Any]) -> str:
    """The study's state line (GET /api/tune's ``state``, ``done``, ``total``, ...)."""
    state = st["state"]
    if state == "idle":
        return "_No study yet._"
    head = {
        "running": "**Running**",
        "stopping": "**Stopping**: the trials running are cut short, the outputs written",
        "done": "**Done**",
        "stopped": "**Stopped** (what finished is kept)",
        "failed": "**Failed**",
    }.get(state, state)
    lines = [
        f"{head}: {st['done']} / {st['total']} trials of {st['preset']}; "
        f"{st['feasible']} feasible, {len(st['front'])} on the front."
    ]
    start = st.get("start")
    if start and not start.get("error"):
        lines.append(
            "Starting point: "
            + ", ".join(f"{o} {start[o]:.4g}" for o in st["objectives"])
            + ("" if start.get("feasible") else " (infeasible)")
        )
    if st.get("error"):
        lines.append(f"`{st['error'][:300]}`")
    if st.get("out"):
        lines.append(f"Folder: `{st['out']}` (trials.csv, pareto.csv, pareto.png, pareto/*.yaml when it ends)")
    return "  \n".join(lines)


def _blank() -> Any:
    import numpy as np

    return np.full((8, 8, 3), 255, dtype=np.uint8)
