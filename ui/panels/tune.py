"""The Tune tab: a background study of the configured settings, its front as it grows, and a point loaded into the arm.

The study is a :class:`server.studies.tune.TuneJob` (the same one ``POST
/api/tune`` drives): optuna's NSGA-II over the fields ticked here, each trial
a closed-loop run of the configured preset on niced worker processes, so
that the live arm keeps real time. The tab sets what ``petc tune`` sets: the
fields and their ranges (``--space``), the objectives, a noise scenario
(``--scenario``), the run length (``--duration``) and the error cap
(``--max-rmse``, default 10x the starting point's RMSE).

The front is a plotly figure (:func:`server.studies.tune.front_plotly`),
redrawn after each round: hovering a trial shows its gains, the loaded point
is ringed, and beside it a note when the paper's point was measured on the
robot with sensor noise and the study has none. The front's points are
listed along the first objective with their units, the one offered first the
lowest transmission at or below the starting point's RMSE; "Load point" loads
one as a new run and pins the run it replaces as A, so that the Runs tab's A/B
table shows the two side by side. Below: every trial in a table and optuna's
parameter importances.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import viser

from server.live.session import Snapshot
from server.schema import Preset
from server.schema.paths import field_meta, split_path
from server.studies.tune import DEFAULT_FIELDS, TuneError, TuneJob, build_space, front_plotly

from .base import Panel, PanelContext
from .runs import pin_note

__all__ = [
    "TunePanel",
    "OBJECTIVE_CHOICES",
    "FIELD_LABELS",
    "TRIALS_RANGE",
    "point_label",
    "default_range",
    "parse_range",
    "trials_markdown",
    "importances_markdown",
]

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

TABLE_ROWS = 40
"""Trials shown in the tab's table (the front first, then along the first objective); trials.csv has them all."""

NOISE_STD_MAX = 1.0
"""The noise scenario's standard deviations: [0, 1] rad and rad/s, as the schema allows."""

_NO_POINT = "(no feasible point yet)"

BROKEN = {
    "q_after_T": "q",
    "dq_after_T": "dq",
    "u_after_T": "u",
    "barrier_breaches": "barrier",
    "miet_below_h": "MIET < h",
    "rmse_over_cap": "cap",
}
"""The trial table's short names of the constraints a trial breaks (``server.studies.tune.CONSTRAINTS``): the
limits of q, dq, u after T, a barrier breach, MIET below h, the error cap."""


def point_label(p: Mapping[str, Any], objectives: Sequence[str], units: Mapping[str, str] | None = None) -> str:
    """A front point in the list: ``#17 · transmission 5.21 % · rmse 0.0271 deg``."""
    units = units or {}
    return " · ".join([f"#{p['number']}", *(f"{o} {p[o]:.4g} {units.get(o, '')}".rstrip() for o in objectives)])


def default_range(preset: Preset, path: str) -> str:
    """The default range of a searched field as the tab's box shows it (``--space`` units: h in s, K as a scale)."""
    d = build_space(preset, fields=[path])[0]
    dt = float(preset.simulation.dt)
    lo, hi = (d.lo * dt, d.hi * dt) if d.kind == "steps" else (d.lo, d.hi)
    return f"{lo:.6g}, {hi:.6g}"


def parse_range(path: str, text: str) -> list[float]:
    """``"0.005, 0.2"`` -> ``[0.005, 0.2]`` (a ``--space`` entry); anything else raises :class:`TuneError` naming the field."""
    parts = [t.strip() for t in str(text).replace(";", ",").split(",")]
    try:
        if len(parts) != 2:
            raise ValueError
        lo, hi = (float(t) for t in parts)
    except ValueError:
        raise TuneError(f"{path} range = {text!r}: allowed: two numbers 'lo, hi' within the field's range") from None
    return [lo, hi]


def _cell(v: Any, unit: str = "") -> str:
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
        return "-"
    return f"{v:.4g}" + (f" {unit}" if unit else "")


def trials_markdown(st: Mapping[str, Any], rows: Sequence[Mapping[str, Any]], limit: int = TABLE_ROWS) -> str:
    """The trial table: the front first, then the feasible, then the rest, each along the first objective."""
    if not rows:
        return "_No finished trial yet._"
    objs, units, space = st["objectives"], st.get("units", {}), st.get("space", [])
    front = {p["number"] for p in st.get("front", [])}

    def key(r: Mapping[str, Any]) -> tuple[int, float]:
        v = r.get(objs[0])
        rank = 0 if r["number"] in front else 1 if r["feasible"] else 2
        return rank, v if isinstance(v, (int, float)) and math.isfinite(v) else math.inf

    head = [
        "trial",
        *(f"{o} [{units[o]}]" if units.get(o) else o for o in objs),
        "verdict",
        *(_setting_head(d) for d in space),
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in sorted(rows, key=key)[:limit]:
        if r["state"] != "COMPLETE":
            verdict = "failed"
        elif r["number"] in front:
            verdict = "front"
        elif r["feasible"]:
            verdict = "feasible"
        else:
            verdict = "breaks " + ", ".join(BROKEN.get(c, c) for c in r.get("violated") or ["?"])
        settings = r.get("settings", {})
        cells = [f"#{r['number']}", *(_cell(r.get(o)) for o in objs), verdict]
        cells += [_setting_cell(d, settings.get(d["name"]), st.get("dt") or 0.0) for d in space]
        lines.append("| " + " | ".join(cells) + " |")
    if len(rows) > limit:
        lines.append(f"\n{len(rows) - limit} more in trials.csv when the study ends.")
    return "\n".join(lines)


def _setting_head(d: Mapping[str, Any]) -> str:
    short = split_path(str(d["path"]))[-1]
    return {"steps": f"{short} [ms]", "scale": f"{short} [x]"}.get(d["kind"], short)


def _setting_cell(d: Mapping[str, Any], v: Any, dt: float) -> str:
    """A searched setting in the table, its unit in the header: h in ms, K as a scale of the preset's."""
    if d["kind"] == "steps" and isinstance(v, (int, float)):
        return f"{int(v) * dt * 1e3:.6g}"
    return _cell(v)


def importances_markdown(st: Mapping[str, Any]) -> str:
    """optuna's parameter importances (PED-ANOVA over the feasible trials) as a table, one column per target."""
    imp = st.get("importances")
    if not imp:
        return "_Parameter importances: after four feasible trials._"
    cols = list(imp)
    params = sorted({p for d in imp.values() for p in d}, key=lambda p: -imp[cols[0]].get(p, 0.0))
    head = ["parameter", *("reaching the front" if c == "front" else c for c in cols)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for p in params:
        lines.append("| " + " | ".join([p, *(f"{imp[c].get(p, 0.0):.2f}" for c in cols)]) + " |")
    return "optuna's parameter importances over the feasible trials (each column sums to 1):\n\n" + "\n".join(lines)


class TunePanel(Panel):
    """The "Tune" tab of the side panel.

    Attributes:
        field_boxes: Path -> checkbox of each searchable field.
        range_boxes: Path -> its range, ``lo, hi`` (h in s, K as a scale of the preset's).
        objectives, trials, seed: The study's settings.
        duration: The run length [s] (the configured preset's by default).
        max_rmse: The error cap: degrees, ``10x`` (the starting point's RMSE times ten, the default) or ``none``.
        noise_q, noise_dq: The noise scenario's standard deviations (rad, rad/s); 0 and 0: no scenario.
        start_btn, stop_btn: Start a study, stop it (what finished is kept).
        status_md, progress: The state and progress.
        front_plot: The front (:func:`server.studies.tune.front_plotly`), after the first round (None before).
        note_md: Beside the front: the error cap, and the note on the paper's point.
        point: The front's points, sorted along the first objective.
        load_btn: Load the chosen point as a new run, pinning the run it replaces as A.
        trials_md, importance_md: Every trial (a table), optuna's parameter importances.
    """

    name = "tune"

    def __init__(self, ctx: PanelContext, side: viser.PanelHandle, job: TuneJob, *, period_s: float = 0.5) -> None:
        super().__init__(ctx)
        self._side = side
        self.job = job
        self.period_s = period_s
        self._shown = -1
        self._points: dict[str, int] = {}
        self._auto: str | None = None  # the point the list last chose itself (the user's own choice is kept)
        self._loaded: int | None = None
        self._drawn: tuple[int, int | None] = (-1, None)
        self._defaults: dict[str, str] = {}
        self._default_duration = 0.0
        self._preset_key: Any = None
        self.front_plot: Any = None

    def setup(self, gui: viser.GuiApi, snap: Snapshot) -> None:
        self._gui = gui
        self._tab = self._keep(self._side.add_tab("Tune"))
        with self._tab:
            gui.add_markdown(
                "Search the gains for the trade-off between **transmissions** and **tracking error**, "
                "every run kept within the limits after T, with no barrier breach and within the error cap. The study runs on "
                f"{self.job.jobs} background worker{'s' if self.job.jobs != 1 else ''}; the arm keeps real time."
            )
            preset = self.ctx.session.configured
            self._defaults = {p: default_range(preset, p) for p in DEFAULT_FIELDS}
            self._default_duration = float(preset.simulation.duration)
            self._preset_key = _preset_key(preset)
            self.field_boxes, self.range_boxes = {}, {}
            with gui.add_folder("Fields searched", expand_by_default=False):
                for p in DEFAULT_FIELDS:
                    self.field_boxes[p] = gui.add_checkbox(FIELD_LABELS[p], True, hint=f"Search {p} over the range below")
                    self.range_boxes[p] = gui.add_text(
                        f"{split_path(p)[-1]} range",
                        self._defaults[p],
                        hint=f"lo, hi as in a petc tune --space file ({'h in seconds, whole multiples of dt' if p == 'trigger.h' else 'a scale of the preset K' if p == 'controller.K' else field_meta(p).unit or 'no unit'}); the default is the schema's range",
                    )
            self.objectives = gui.add_dropdown(
                "objectives", OBJECTIVE_CHOICES, initial_value=OBJECTIVE_CHOICES[0], hint="Both minimized (iet: maximized)"
            )
            self.trials = gui.add_number(
                "trials", 100, min=TRIALS_RANGE[0], max=TRIALS_RANGE[1], step=1, hint="Closed-loop runs in the study (2-5000)"
            )
            self.seed = gui.add_number("seed", 0, min=0, max=2**32 - 1, step=1, hint="The same seed gives the same trials")
            self.duration = gui.add_number(
                "run length [s]",
                self._default_duration,
                min=0.0,
                step=0.5,
                hint="Simulated time of each trial (petc tune --duration)",
            )
            self.max_rmse = gui.add_text(
                "max RMSE [deg]",
                "10x",
                hint="The error cap (petc tune --max-rmse): degrees, 10x = ten times the starting point's RMSE, or none",
            )
            with gui.add_folder("Noise scenario", expand_by_default=False):
                gui.add_markdown(
                    "Every trial runs with this measurement noise (`simulation.noise`, petc tune --scenario); "
                    "0 and 0: none. The paper's FR3 figures are the robot's, with its sensor noise: "
                    "dq 0.02 rad/s brackets them (docs/paper-map.md, 7.6)."
                )
                self.noise_q = gui.add_number("q std [rad]", 0.0, min=0.0, max=NOISE_STD_MAX, step=1e-5)
                self.noise_dq = gui.add_number("dq std [rad/s]", 0.0, min=0.0, max=NOISE_STD_MAX, step=1e-4)
            self.start_btn = gui.add_button("Start study", icon=viser.Icon.PLAYER_PLAY, hint="Tune the configured settings")
            self.stop_btn = gui.add_button("Stop study", icon=viser.Icon.PLAYER_STOP, disabled=True, hint="What finished is kept")
            self.progress = gui.add_progress_bar(0.0, visible=False)
            self.status_md = gui.add_markdown("_No study yet._")
            self._plot_order = self.status_md.order + 0.01  # the figure goes here at the first round
            self.note_md = gui.add_markdown("", visible=False)
            self.point = gui.add_dropdown(
                "front point",
                (_NO_POINT,),
                initial_value=_NO_POINT,
                hint="Sorted along the first objective; first offered: the lowest transmission at or below the starting point's RMSE",
            )
            self.load_btn = gui.add_button(
                "Load point (pins this run as A)",
                disabled=True,
                hint="Run the chosen point's settings as a new run; a run you pinned stays A, else the run it replaces is pinned as A (Runs tab)",
            )
            with gui.add_folder("Trials", expand_by_default=False):
                self.trials_md = gui.add_markdown("_No study yet._")
            with gui.add_folder("Parameter importances", expand_by_default=False):
                self.importance_md = gui.add_markdown("_No study yet._")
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
            preset = self.ctx.session.configured
            space = {
                p: parse_range(p, self.range_boxes[p].value)
                for p in fields
                if self.range_boxes[p].value.strip() != default_range(preset, p)
            }
            duration = self.duration.value
            if not isinstance(duration, (int, float)) or not math.isfinite(duration):
                raise TuneError(f"run length = {duration!r}: allowed: a number of seconds past T")
            cfg = self.job.configure(
                preset,
                fields=fields,
                space=space or None,
                objectives=self.objectives.value,
                trials=int(trials),
                seed=int(seed),
                scenario=self._noise_scenario(),
                duration=None if abs(float(duration) - float(preset.simulation.duration)) < 1e-12 else float(duration),
                max_rmse=self.max_rmse.value,
            )
            self.job.start(cfg)
        except TuneError as e:
            self.ctx.refuse(e, client)
            return False
        self.ctx.clear_error()
        self.ctx.notify("Tune", f"Study of {cfg.preset.name} started: {cfg.trials} trials, in {cfg.out}", client)
        self._refresh()
        return True

    def _noise_scenario(self) -> dict[str, float] | None:
        """The noise scenario's fields (None when both are 0); a value out of [0, 1] raises :class:`TuneError`."""
        out = {}
        for path, box, unit in (
            ("simulation.noise.q_std", self.noise_q, "rad"),
            ("simulation.noise.dq_std", self.noise_dq, "rad/s"),
        ):
            v = box.value
            if not isinstance(v, (int, float)) or not math.isfinite(v) or not 0 <= v <= NOISE_STD_MAX:
                raise TuneError(f"noise {path} = {v!r}: allowed: [0, {NOISE_STD_MAX:g}] {unit}")
            if v > 0:
                out[path] = float(v)
        return out or None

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
        self._loaded = number
        self._draw(self.job.status())
        return number

    # -- drawing ----------------------------------------------------------------------------------

    def update(self, snap: Snapshot) -> None:
        self._follow_preset()
        self._refresh()

    def _follow_preset(self) -> None:
        """A new configured preset (another dt, run length or K) moves the default ranges and run length the user kept."""
        preset = self.ctx.session.configured
        key = _preset_key(preset)
        if key == self._preset_key:
            return
        self._preset_key = key
        for p, box in self.range_boxes.items():
            new = default_range(preset, p)
            if box.value.strip() == self._defaults[p] and new != box.value:
                box.value = new
            self._defaults[p] = new
        if self.duration.value == self._default_duration:
            self.duration.value = float(preset.simulation.duration)
        self._default_duration = float(preset.simulation.duration)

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
        self._draw(st)
        labels = {point_label(p, st["objectives"], st.get("units")): p["number"] for p in st["front"]}
        options = tuple(labels) or (_NO_POINT,)
        first = next((k for k, n in labels.items() if n == st.get("selected")), options[0])
        if tuple(self.point.options) != options:
            value = self.point.value
            self.point.options = options
            # the user's own choice is kept while it is on the front; otherwise the point offered first
            self.point.value = value if value in options and value != self._auto else first
        elif self.point.value == self._auto and first != self._auto:
            self.point.value = first
        self._auto = first
        self._points = labels
        self.load_btn.disabled = not labels
        md = trials_markdown(st, job.trials())
        if md != self.trials_md.content:
            self.trials_md.content = md
        md = importances_markdown(st)
        if md != self.importance_md.content:
            self.importance_md.content = md

    def _draw(self, st: Mapping[str, Any]) -> None:
        """The front's figure (once per round, or when the loaded point changes) and the note beside it."""
        if st["state"] == "idle" or not st.get("space"):
            return
        note = " ".join(
            x
            for x in (f"Error cap: {st.get('max_rmse_text')}." if st.get("max_rmse_text") else "", st.get("paper_note", ""))
            if x
        )
        if note and st.get("paper_note"):
            note = note.replace(st["paper_note"], f"**{st['paper_note']}**")
        if note != self.note_md.content:
            self.note_md.content = note
        if self.note_md.visible != bool(note):
            self.note_md.visible = bool(note)
        if (self.job.version, self._loaded) == self._drawn or not job_has_rows(self.job):
            return
        self._drawn = (self.job.version, self._loaded)
        fig = front_plotly({**st, "rows": self.job.trials()}, loaded=self._loaded)
        if self.front_plot is None:
            with self._tab:
                self.front_plot = self._keep(
                    self._gui.add_plotly(fig, aspect=0.85, order=self._plot_order, config={"displaylogo": False})
                )
        else:
            self.front_plot.figure = fig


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
            + ", ".join(f"{o} {start[o]:.4g} {st.get('units', {}).get(o, '')}".rstrip() for o in st["objectives"])
            + ("" if start.get("feasible") else " (infeasible)")
        )
    if st.get("error"):
        lines.append(f"`{st['error'][:300]}`")
    if st.get("out"):
        lines.append(f"Folder: `{st['out']}` (trials.csv, pareto.csv, pareto.png, pareto/*.yaml when it ends)")
    return "  \n".join(lines)


def job_has_rows(job: TuneJob) -> bool:
    """Whether the study has reported a round (the figure is drawn from then on)."""
    return bool(job.trials())


def _preset_key(preset: Preset) -> tuple[Any, ...]:
    return (float(preset.simulation.dt), float(preset.simulation.duration), tuple(preset.controller.K), preset.name)
