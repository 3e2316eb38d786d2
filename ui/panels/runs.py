"""The Runs tab: the last finished runs, "Pin as A", a kept run's record and settings, and the A/B table while A is pinned.

For the run selected: its settings in full (where they came from, every field
changed against the shipped preset they descend from), "Use these settings"
(load them as the current settings, a new run), "Export this run's YAML" (the
file of ``GET /api/runs/{run_id}/preset.yaml``, which ``petc simulate``
reproduces the run from, or whose first lines say why not).

The list is ``session.runs`` (:mod:`server.live.runs`): a run enters it when
it ends at its duration or is reset after it produced samples. The A/B table
is ``session.compare()`` (``server.studies.compare.compare_metrics``, the
table of ``GET /api/compare`` and ``petc compare``): A is the pinned run, B
the running run (or the last finished one while none runs). It lists the
settings that differ (``settings_diff``, as ``petc compare`` does), then the
metrics with each joint's RMSE, as HTML tables sized for the side panel at
1440 px: small tabular figures that never wrap, so numbers do not run into
each other, and labels that wrap in their own column.
"""

from __future__ import annotations

import html
import math
from typing import Any

import viser

from server.live.runs import RunNotKept, RunSummary
from server.live.session import Snapshot
from server.schema import PresetError
from server.studies.compare import format_row

from ._format import fmt
from .base import Panel, PanelContext

__all__ = ["RunsPanel", "LATEST", "runs_markdown", "compare_markdown", "setting_text", "run_markdown", "pin_note"]

LATEST = "latest finished run"
"""The run selector's first choice: the newest kept run, whichever it is."""

_LIST_ROWS = 20
_DIFF_ROWS = 12
"""Settings listed in the A/B table at most (``GET /api/compare`` has them all)."""
_TABLE = '<table style="font-size: 12px; font-variant-numeric: tabular-nums; width: 100%; margin-bottom: 10px">'
_TH = '<th style="padding: 2px 3px 2px 7px; text-align: {align}">'
_TEXT = '<td style="padding: 2px 3px 2px 7px">'
_NUM = '<td style="padding: 2px 3px 2px 7px; text-align: right; white-space: nowrap">'


def _max_finite(xs: Any) -> float | None:
    vals = [x for x in (xs or []) if isinstance(x, (int, float)) and math.isfinite(x)]
    return max(vals) if vals else None


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def runs_markdown(runs: list[RunSummary], pinned: int | None) -> str:
    """The run list, newest first: id, preset, settings summary, transmission, max RMSE, breaches (A marked).

    The limit violations and the other metrics of a run are in ``GET /api/runs`` and in the A/B table.
    """
    if not runs:
        return "_No finished run yet: a run enters the list when it ends at its duration, or when it is reset after it ran._"
    head = "| run | preset | settings | transmission | max RMSE q | breaches |\n|---:|---|---|---:|---:|---:|"
    lines = [head]
    for r in reversed(runs[-_LIST_ROWS:]):
        m = r.metrics
        rmse = _max_finite(m.get("rmse_q_deg"))
        tag = f"**{r.run_id} (A)**" if r.run_id == pinned else str(r.run_id)
        ended = "" if r.ended == "end" else f" ({r.ended} at {r.sim_s:.2f} s)"
        lines.append(
            f"| {tag} | {_cell(r.preset)}{ended} | {_cell(_label(r.settings))} | "
            f"{fmt(m.get('transmission_pct'), '%', 4)} | {'–' if rmse is None else f'{rmse:.3g} deg'} | "
            f"{m.get('barrier_breaches', 0)} |"
        )
    return "\n".join(lines)


def _html_table(head: tuple[tuple[str, str], ...], body: list[tuple[tuple[str, str], ...]]) -> str:
    """An HTML table (one line per row: Markdown ends a raw HTML block at a blank line).

    ``head`` and each row are (text, ``"num"`` or ``"text"``) per column; texts are escaped here.
    """
    th = "".join(_TH.format(align="right" if kind == "num" else "left") + html.escape(t) + "</th>" for t, kind in head)
    rows = ["<tr>" + "".join((_NUM if k == "num" else _TEXT) + html.escape(t) + "</td>" for t, k in r) + "</tr>" for r in body]
    return _TABLE + "<thead><tr>" + th + "</tr></thead><tbody>" + "".join(rows) + "</tbody></table>"


def setting_text(v: Any) -> str:
    """A setting's value in the A/B table: numbers to 6 significant digits, a list in full up to 8 entries."""
    if isinstance(v, bool) or v is None or isinstance(v, str):
        return "–" if v is None else str(v)
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list):
        items = [setting_text(x) for x in v]
        return "[" + ", ".join(items if len(items) <= 8 else [*items[:3], f"… ({len(items)} values)"]) + "]"
    return str(v)


def _diff_part(table: dict[str, Any]) -> str:
    diff = table.get("settings_diff")
    if table.get("same_run"):
        return ""
    if diff is None:
        return "_Which settings differ is not known: a run's record, which holds its settings, was dropped to bound memory._"
    if not diff:
        return "**Same settings** (in force at the end of each run; B: now): only the run itself differs."
    shown = diff[:_DIFF_ROWS]
    body = [((d["path"], "text"), (setting_text(d["a"]), "text"), (setting_text(d["b"]), "text")) for d in shown]
    more = f" (+{len(diff) - _DIFF_ROWS} more in GET /api/compare)" if len(diff) > _DIFF_ROWS else ""
    return (
        f"**{len(diff)} setting{'s' if len(diff) != 1 else ''} differ{'s' if len(diff) == 1 else ''}** "
        f"(in force at the end of each run; B: now){more}:\n\n"
        + _html_table((("setting", "text"), ("A", "text"), ("B", "text")), body)
    )


def run_markdown(run: RunSummary | None) -> str:
    """The selected run's settings: where they came from, every field changed against the shipped preset
    (shipped -> run), the ones changed against the preset as loaded, and whether its YAML reproduces it."""
    if run is None:
        return "_No finished run selected._"
    st = run.settings
    origin = st.get("origin") or run.preset
    lineage, shipped = st.get("lineage"), st.get("shipped")
    head, label = str(origin), str(st.get("label") or origin)
    if shipped and origin != shipped:
        head += f" of {shipped}" if lineage == f"{shipped} (via {origin})" else f", derived from {lineage}"
    if label.startswith(str(origin)):
        head += label[len(str(origin)) :]  # what was changed against it
    md = f"**run {run.run_id}** ({_cell(run.preset)}): {_cell(head)}"
    edited = st.get("edited") or {}
    if edited:
        md += "  \nchanged against " + _cell(str(origin)) + ": " + ", ".join(f"`{p}`" for p in edited)
    changed = st.get("changed") or {}
    if shipped and changed:
        md += f"\n\n| against {_cell(shipped)} | shipped | this run |\n|---|---:|---:|\n"
        md += "\n".join(f"| `{p}` | {_cell(setting_text(a))} | {_cell(setting_text(b))} |" for p, (a, b) in changed.items())
    elif shipped:
        md += f"  \nas shipped ({_cell(shipped)})"
    else:
        md += "  \n" + _cell(str(st.get("text", "")))
    if run.notes:
        md += "\n\n⚠ its YAML does not reproduce it exactly: " + "; ".join(_cell(n) for n in run.notes)
    elif run.config is not None:
        md += "\n\n`petc simulate` on its YAML reproduces its metrics."
    return md


def pin_note(run: RunSummary | None, *, kept: bool) -> str:
    """What A is after a load (``LiveSession.load_and_pin``): the user's pin kept, or the replaced run pinned."""
    if run is None:
        return "no run is pinned as A (the replaced run had no samples)"
    origin = run.settings.get("origin") or run.preset
    which = "your pin, kept" if kept else "the run it replaced"
    return f"A is run {run.run_id} ({origin}, {which}): the Runs tab compares the two"


def _label(settings: dict[str, Any]) -> str:
    """A run's settings in a few words for the list (every change is in the selected run's table):
    its label, and how many fields differ from the shipped preset when the label does not list them."""
    label = str(settings.get("label") or settings.get("text", ""))[:120]
    n = len(settings.get("changed") or {})
    if settings.get("shipped") and settings.get("origin") != settings.get("shipped") and n:
        label += f" ({n} field{'s' if n > 1 else ''} off {settings['shipped']})"
    return label


def compare_markdown(table: dict[str, Any]) -> str:
    """The A/B table of ``session.compare()``: which runs A and B are, the settings that differ, the metrics.

    The metrics come one per row (each joint's RMSE among them) with A, B, B - A and the change in %.
    """
    a, b = table["a"], table["b"]
    head = f"**A**: run {a['run_id']} ({a['preset']})  \n**B**: run {b['run_id']} ({b['preset']}, {b['which']})"
    if table.get("same_run"):
        head += "  \n_B is A itself: change a setting and reset (or let the next run go) to compare._"
    body = [
        ((r["label"] + (f" [{r['unit']}]" if r["unit"] else ""), "text"), *((c, "num") for c in format_row(r)))
        for r in table["rows"]
    ]
    metrics = _html_table((("metric", "text"), ("A", "num"), ("B", "num"), ("B − A", "num"), ("change", "num")), body)
    return "\n\n".join(part for part in (head, _diff_part(table), metrics) if part)


class RunsPanel(Panel):
    """The "Runs" tab of the side panel.

    Attributes:
        list_md: The run list.
        select: Which kept run the buttons act on (:data:`LATEST` or ``"run N"``).
        pin_btn, unpin_btn, download_btn: Pin the selected run as A, unpin, download its ``.npz``.
        use_btn, yaml_btn: Load the selected run's settings as the current settings; download them as YAML.
        run_md: The selected run's settings (:func:`run_markdown`).
        compare_md: The A/B table (hidden while no run is pinned).
    """

    name = "runs"

    def __init__(self, ctx: PanelContext, side: viser.PanelHandle, *, period_s: float = 0.5) -> None:
        super().__init__(ctx)
        self._side = side
        self.period_s = period_s
        self._shown: tuple[Any, ...] = ()

    def setup(self, gui: viser.GuiApi, snap: Snapshot) -> None:
        with self._keep(self._side.add_tab("Runs")):
            self.select = gui.add_dropdown("run", (LATEST,), initial_value=LATEST, hint="The kept run the buttons below act on")
            self.pin_btn = gui.add_button(
                "Pin as A", hint="Keep this run as A: the table below compares it with B, the running (or last) run"
            )
            self.unpin_btn = gui.add_button("Unpin A", hint="Compare with no run", disabled=True)
            self.download_btn = gui.add_button("Download run .npz", hint="The selected run's record (petc compare reads it)")
            self.use_btn = gui.add_button(
                "Use these settings", hint="Load the selected run's settings as the current settings (a new run)"
            )
            self.yaml_btn = gui.add_button(
                "Export this run's YAML", hint="The selected run's settings as a preset file (petc simulate reproduces it)"
            )
            self.run_md = gui.add_markdown(run_markdown(None))
            self.compare_md = gui.add_markdown("", visible=False)
            self.list_md = gui.add_markdown(runs_markdown([], None))

        self.pin_btn.on_click(lambda ev: self.pin_selected(client=ev.client))
        self.unpin_btn.on_click(lambda ev: self.unpin())
        self.download_btn.on_click(lambda ev: self.download_selected(client=ev.client))
        self.use_btn.on_click(lambda ev: self.use_selected(client=ev.client))
        self.yaml_btn.on_click(lambda ev: self.export_selected(client=ev.client))
        self.select.on_update(lambda ev: self._refresh())

    # -- actions (tests call them too) -----------------------------------------------------

    def selected(self) -> RunSummary | None:
        """The kept run the selector names (the newest for :data:`LATEST`), or None."""
        runs = self.ctx.session.runs
        value = self.select.value
        if value == LATEST or not value.startswith("run "):
            return runs.latest()
        try:
            return runs.get(int(value.split()[1]))
        except (RunNotKept, ValueError, IndexError):
            return None

    def pin_selected(self, *, client: viser.ClientHandle | None = None) -> int | None:
        """Pin the selected run as A; returns its id (None: no run kept yet, said in a notification)."""
        run = self.selected()
        if run is None:
            self.ctx.notify("Pin as A", "No finished run yet: let a run end, or reset one that ran.", client, color="yellow")
            return None
        self.ctx.session.pin(run.run_id)
        self.ctx.notify("Pinned as A", f"run {run.run_id} ({run.preset}): change a setting and reset to compare.", client)
        self._refresh()
        return run.run_id

    def unpin(self) -> None:
        self.ctx.session.unpin()
        self._refresh()

    def download_selected(self, *, client: viser.ClientHandle | None = None) -> str | None:
        """Send the selected run's ``.npz``; returns its file name (None: nothing to send, said in a notification)."""
        run = self.selected()
        if run is None:
            self.ctx.notify("Download", "No finished run yet.", client, color="yellow")
            return None
        try:
            data = run.npz_bytes()
        except RunNotKept as e:
            self.ctx.notify("Download", str(e), client, color="yellow")
            return None
        name = f"{run.preset}_run{run.run_id}.npz"
        self.ctx.send(name, data, client)
        return name

    def use_selected(self, *, client: viser.ClientHandle | None = None) -> int | None:
        """Load the selected run's settings as the current settings (a new run); returns its id (None: refused)."""
        run = self.selected()
        if run is None or run.config is None:
            self.ctx.notify("Use these settings", "No finished run with its settings yet.", client, color="yellow")
            return None
        try:
            self.ctx.session.load(run.config)
        except PresetError as e:
            self.ctx.refuse(e, client)
            return None
        self.ctx.clear_error()
        self.ctx.notify(
            "Settings loaded", f"run {run.run_id}'s settings ({run.settings.get('origin', run.preset)}) run now.", client
        )
        return run.run_id

    def export_selected(self, *, client: viser.ClientHandle | None = None) -> str | None:
        """Send the selected run's settings as ``<preset>_run<id>.yaml``; returns the YAML (None: nothing to send)."""
        run = self.selected()
        if run is None or run.config is None:
            self.ctx.notify("Export", "No finished run with its settings yet.", client, color="yellow")
            return None
        text = run.preset_yaml()
        self.ctx.send(f"{run.preset}_run{run.run_id}.yaml", text.encode("utf-8"), client)
        if run.notes:
            self.ctx.notify("Exported, with a caveat", "; ".join(run.notes), client, color="yellow")
        return text

    # -- drawing ------------------------------------------------------------------------------

    def update(self, snap: Snapshot) -> None:
        self._refresh()

    def _refresh(self) -> None:
        session = self.ctx.session
        runs = session.runs.list()
        pinned = session.pinned()
        pid = pinned.run_id if pinned is not None else None
        key = (tuple(r.run_id for r in runs), pid, tuple(r.record is not None for r in runs), self.select.value)
        if key != self._shown:
            self._shown = key
            self.list_md.content = runs_markdown(runs, pid)
            options = (LATEST, *(f"run {r.run_id}" for r in reversed(runs)))
            value = self.select.value
            if tuple(self.select.options) != options:
                self.select.options = options
                self.select.value = value if value in options else LATEST
            self.unpin_btn.disabled = pinned is None
            md = run_markdown(self.selected())
            if md != self.run_md.content:
                self.run_md.content = md
        if pinned is None:
            if self.compare_md.visible:
                self.compare_md.visible = False
            return
        md = compare_markdown(session.compare())
        if md != self.compare_md.content:
            self.compare_md.content = md
        if not self.compare_md.visible:
            self.compare_md.visible = True
