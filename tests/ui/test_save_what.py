"""What Save preset and Export YAML write, and the Runs tab's own settings of a kept run (issue 21, parts 1 and 5).

A real ``viser.ViserServer`` and a ``Dashboard`` over a real live session (the
``dash`` fixture); the session runs short fr3 runs at full speed. The page's
note says which settings are written and names each field that differs from
the run on screen; the saved and exported files keep the lineage to the
shipped preset; a study point loaded from elsewhere is listed, so Load
preset loads it again; the Runs tab uses and exports a kept run's settings.
"""

from __future__ import annotations

import math

import pytest

from server.schema import load_preset, preset_from_dict, preset_from_yaml
from server.schema.store import UserPresets
from ui.panels.presets import LOADED_PREFIX, writes_markdown
from ui.panels.run import finished_note
from ui.panels.runs import pin_note, run_markdown


def point(name: str = "fr3_paper_h1_t226", alpha: float = 0.277, duration: float = 0.3):
    data = load_preset("fr3_paper_h1").model_dump(mode="json")
    data.update(name=name)
    data["trigger"]["alpha"] = alpha
    data["controller"]["omega"] = 6.0
    data["simulation"]["duration"] = duration
    return preset_from_dict(data)


@pytest.fixture
def session(live_session):
    return live_session(point(), speed=math.inf)


class Sent:
    def __init__(self, dash) -> None:
        self.files: list[tuple[str, bytes]] = []
        self.notes: list[tuple[str, str, str]] = []
        ctx = dash.panels.presets.ctx
        ctx.send = lambda filename, data, client: self.files.append((filename, data))
        ctx.notify = lambda title, body, client, color="blue": self.notes.append((title, body, color))


def _ended(session, wait_for, run_id: int = 0) -> None:
    wait_for(lambda: session.snapshot().run_id == run_id and session.snapshot().done, what=f"run {run_id} to end")
    wait_for(lambda: any(r.run_id == run_id for r in session.runs.list()), what=f"run {run_id} kept")


def test_save_and_export_say_what_they_write_and_name_the_fields_the_run_on_screen_lacks(dash, session, wait_for, tmp_path):
    sent = Sent(dash)
    session.start()
    _ended(session, wait_for)
    presets = dash.panels.presets
    dash.update_once(force=True)
    assert presets.writes_md.content.startswith("Save preset and Export YAML write the **configured settings**: those of run 0")
    session.patch({"trigger": {"alpha": 0.05}})  # typed, not run: run 0 on screen ran 0.277
    dash.update_once(force=True)
    md = presets.writes_md.content
    assert md.startswith("⚠") and "`trigger.alpha` (0.05; the run: 0.277)" in md and "Reset" in md
    assert dash.save_preset("fast")
    title, body, color = sent.notes[-1]
    assert color == "yellow" and "not run 0's on screen" in body and "trigger.alpha" in body
    saved = UserPresets(tmp_path).load("fast")
    assert saved.trigger.alpha == 0.05
    assert saved.description == (
        "derived from fr3_paper_h1 (via study point #226), changed: controller.omega, simulation.duration, trigger.alpha"
    )
    text = dash.export_preset()
    assert sent.files[-1][0] == "fr3_paper_h1_t226-tuned.yaml" and "trigger.alpha" in sent.notes[-1][1]
    assert preset_from_yaml(text).description == saved.description
    session.reset()  # run them: the note says so
    _ended(session, wait_for, 1)
    dash.update_once(force=True)
    assert presets.writes_md.content.startswith("Save preset and Export YAML write the **configured settings**: those of run 1")
    n = len(sent.notes)
    dash.export_preset()
    assert sent.notes[n:] == [] and sent.files[-1][0] == "fr3_paper_h1_t226-tuned.yaml"  # no warning: nothing to say


def test_a_point_loaded_elsewhere_is_listed_so_load_preset_loads_it_again(dash, session, wait_for):
    presets = dash.panels.presets
    session.load(point("fr3_paper_h1_t40", alpha=0.1))  # Load point, or the REST API
    dash.update_once(force=True)
    assert presets.dropdown.value == LOADED_PREFIX + "fr3_paper_h1_t40"
    assert LOADED_PREFIX + "fr3_paper_h1_t40" in presets.dropdown.options
    session.load(load_preset("fr3_paper_h1"))
    dash.update_once(force=True)
    assert presets.dropdown.value == "fr3_paper_h1"
    assert dash.load_preset(LOADED_PREFIX + "fr3_paper_h1_t40")
    assert session.snapshot().configured.trigger.alpha == 0.1
    # a shipped name with other settings (a run's, a --set) is not the shipped preset the list has
    session.load(load_preset("fr3_paper_h1", ["trigger.alpha=0.2"]))
    dash.update_once(force=True)
    assert presets.dropdown.value == LOADED_PREFIX + "fr3_paper_h1"
    assert dash.load_preset("fr3_paper_h1") and dash.load_preset(LOADED_PREFIX + "fr3_paper_h1")
    assert session.snapshot().configured.trigger.alpha == 0.2


def test_the_runs_tab_uses_and_exports_a_kept_runs_settings(dash, session, wait_for):
    sent = Sent(dash)
    runs = dash.panels.runs
    session.start()
    _ended(session, wait_for)
    session.patch({"controller": {"omega": 7.0}})
    session.reset()
    _ended(session, wait_for, 1)
    dash.update_once(force=True)
    runs.select.value = "run 1"
    runs._refresh()
    md = runs.run_md.content
    assert md.startswith("**run 1** (fr3_paper_h1_t226): study point #226 of fr3_paper_h1, omega changed  \n")
    assert "| 1 | fr3_paper_h1_t226 | study point #226, omega changed (3 fields off fr3_paper_h1) |" in runs.list_md.content
    assert "changed against study point #226: `controller.omega`" in md
    assert "| `controller.omega` | 5 | 7 |" in md and "| `trigger.alpha` | 0.03 | 0.277 |" in md
    assert "reproduces its metrics" in md
    text = runs.export_selected()
    assert sent.files[-1][0] == "fr3_paper_h1_t226_run1.yaml" and preset_from_yaml(text).controller.omega == 7.0
    assert dash.save_preset("keep") and dash.panels.presets.dropdown.value == "user: keep"
    runs.select.value = "run 0"
    assert runs.use_selected() == 0
    dash.update_once(force=True)
    assert dash.panels.presets.dropdown.value == LOADED_PREFIX + "fr3_paper_h1_t226"  # what runs, not "keep"
    wait_for(lambda: session.snapshot().run_id == 2, what="run 0's settings running")
    assert session.snapshot().configured.controller.omega == 6.0


def test_the_notes_of_a_finished_run_and_of_a_point_loaded_with_a_pin(dash, session, wait_for):
    session.start()
    _ended(session, wait_for)
    assert "Run 0 is finished" in finished_note(session.snapshot())
    assert "Reset starts a new run" in finished_note(session.snapshot())
    run = session.runs.get(0)
    assert pin_note(run, kept=True) == "A is run 0 (study point #226, your pin, kept): the Runs tab compares the two"
    assert "the run it replaced" in pin_note(run, kept=False)
    assert run_markdown(None) == "_No finished run selected._"


def test_the_note_names_a_field_the_run_had_other_values_of_before_a_live_change(dash, session, wait_for):
    session.load(point(duration=5.0))
    session.set_speed(1.0)
    session.start()
    wait_for(lambda: session.snapshot().t > 0.05, what="the run under way")
    session.patch({"controller": {"rho": 4.0}})
    wait_for(lambda: session.snapshot().record.param_changes, timeout=60.0, what="the live change in force")
    md = writes_markdown(session.snapshot())
    assert md.startswith("⚠") and "ran other values before a live change" in md and "`controller.rho` (4;" in md
