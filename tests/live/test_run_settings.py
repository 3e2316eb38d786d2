"""A kept run's settings: labelled by where they came from, exported as YAML that reproduces the run, used again.

``GET /api/runs/{run_id}/preset.yaml`` fed to ``petc simulate`` gives the run's metrics exactly; its
description keeps the lineage to the shipped preset; ``GET /api/runs`` labels the run by its origin (a
study point, and what was changed against it) with every field changed against the shipped preset.
"""

from __future__ import annotations

import json
import math

import pytest
from fastapi.testclient import TestClient

from server.cli import main
from server.live.api import ApiConfig, create_app
from server.schema import load_preset, preset_from_dict, preset_from_yaml

API = "http://127.0.0.1:8081"

# What petc simulate reports of a run that the live session reports alike (wall times, the engine aside).
_COMPARED = (
    "transmission_pct",
    "events",
    "samples",
    "monitoring_instants",
    "events_transient",
    "events_steady",
    "iet_min_s",
    "iet_mean_s",
    "iet_max_s",
    "rmse_q_deg",
    "rmse_dq_deg_s",
    "barrier_breaches",
    "max_xi_over_omega",
    "violations",
    "saturated_instants",
    "settle_s",
)


def study_point(duration: float = 0.6):
    """A study point of fr3_paper_h1 as ``petc tune`` names it (``<start>_t<N>``): K halved, alpha and omega, gamma1, T."""
    data = load_preset("fr3_paper_h1").model_dump(mode="json")
    data["name"] = "fr3_paper_h1_t226"
    data["controller"].update(K=[k * 0.5 for k in data["controller"]["K"]], omega=6.0, gamma1=1.5, T=0.3)
    data["trigger"]["alpha"] = 0.277
    data["simulation"]["duration"] = duration
    return preset_from_dict(data)


def simulate_json(path, capsys) -> dict:
    capsys.readouterr()
    assert main(["simulate", "--preset", str(path), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.fixture
def held_edit(live_session, wait_for):
    """A session that ran the study point, then the point with omega edited (run 1, a whole run), and holds."""
    s = live_session(study_point(), speed=math.inf, start=True)
    wait_for(lambda: s.snapshot().done and s.runs.list(), what="the study point's run to end")
    s.patch({"controller": {"omega": 7.0}})
    s.reset()
    wait_for(lambda: s.snapshot().run_id == 1 and s.snapshot().done, what="the edited run to end")
    wait_for(lambda: len(s.runs.list()) == 2, what="both runs kept")
    return s


def test_a_runs_yaml_fed_to_petc_simulate_gives_its_metrics_exactly(held_edit, tmp_path, capsys):
    with TestClient(create_app(held_edit, ApiConfig()), base_url=API) as client:
        listed = {r["run_id"]: r for r in client.get("/api/runs").json()["runs"]}
        r = client.get("/api/runs/1/preset.yaml")
        assert r.status_code == 200 and r.headers["x-petc-reproduces"] == "true"
        assert 'filename="fr3_paper_h1_t226_run1.yaml"' in r.headers["content-disposition"]
        assert client.get("/api/runs/7/preset.yaml").status_code == 404
    assert listed[1]["reproducible"] is True and listed[1]["notes"] == []
    path = tmp_path / "run1.yaml"
    path.write_text(r.text)
    preset = preset_from_yaml(r.text)
    assert preset.controller.omega == 7.0 and preset.trigger.alpha == 0.277
    assert preset.description == (
        "derived from fr3_paper_h1 (via study point #226), changed: controller.K, controller.T, controller.gamma1, "
        "controller.omega, simulation.duration, trigger.alpha"
    )
    ours = simulate_json(path, capsys)
    live = listed[1]["metrics"]
    for key in _COMPARED:
        assert ours[key] == live[key], key
    assert ours["samples"] == 600


def test_a_runs_summary_says_where_its_settings_came_from_and_every_change(held_edit):
    with TestClient(create_app(held_edit, ApiConfig()), base_url=API) as client:
        runs = {r["run_id"]: r for r in client.get("/api/runs").json()["runs"]}
    point, edited = runs[0]["settings"], runs[1]["settings"]
    assert point["key"]["K_scale"] == pytest.approx(0.5) and edited["key"]["K_scale"] == pytest.approx(0.5)
    assert point["key"]["gamma1"] == 1.5 and point["key"]["T"] == 0.3 and point["key"]["gamma2"] == 0.4
    assert point["origin"] == "study point #226" and point["shipped"] == "fr3_paper_h1" and point["edited"] == {}
    assert point["text"].startswith("study point #226 of fr3_paper_h1; against fr3_paper_h1: controller.K ")
    assert edited["text"].startswith("study point #226 of fr3_paper_h1, omega changed; against fr3_paper_h1: ")
    assert edited["edited"] == {"controller.omega": [6.0, 7.0]}
    assert set(edited["changed"]) == {
        "controller.K",
        "controller.T",
        "controller.gamma1",
        "controller.omega",
        "simulation.duration",
        "trigger.alpha",
    }
    assert edited["changed"]["controller.omega"] == [5.0, 7.0]
    assert "user preset" not in point["text"] + edited["text"]


def test_a_run_retuned_kicked_or_cut_short_says_its_yaml_does_not_reproduce_it(live_session, wait_for):
    s = live_session(study_point(duration=5.0), speed=1.0, start=True)
    wait_for(lambda: s.snapshot().t > 0.05, what="the run under way")
    s.patch({"trigger": {"alpha": 0.1}})
    s.kick()
    wait_for(lambda: s.snapshot().record.param_changes and s.snapshot().t > 0.2, what="the live change in force")
    s.reset()
    wait_for(lambda: s.runs.list(), what="the run kept")
    (run,) = s.runs.list()
    assert [n.split(" ")[0] for n in run.notes] == ["retuned", "kicked", "cut"], run.notes
    assert "trigger.alpha" in run.notes[0] and "of 5 s" in run.notes[2]
    text = run.preset_yaml()
    assert "does not give the run's metrics exactly" in text.splitlines()[1]
    assert preset_from_yaml(text).trigger.alpha == 0.1  # the settings in force at its end
    with TestClient(create_app(s, ApiConfig()), base_url=API) as client:
        r = client.get(f"/api/runs/{run.run_id}/preset.yaml")
        assert r.headers["x-petc-reproduces"] == "false"
        assert client.get("/api/runs").json()["runs"][0]["reproducible"] is False


def test_post_load_uses_a_kept_runs_settings(held_edit, wait_for):
    with TestClient(create_app(held_edit, ApiConfig()), base_url=API) as client:
        r = client.post("/api/runs/0/load")
        assert r.status_code == 200 and r.json() == {"ok": True, "loaded": "fr3_paper_h1_t226", "from_run": 0}
        wait_for(lambda: held_edit.snapshot().run_id == 2, what="the new run")
        assert held_edit.snapshot().configured.controller.omega == 6.0
        assert client.post("/api/runs/9/load").status_code == 404


def test_resume_of_a_finished_run_says_so_and_starts_no_run(held_edit, wait_for):
    with TestClient(create_app(held_edit, ApiConfig()), base_url=API) as client:
        body = client.post("/api/resume").json()
    assert body["finished"] is True and "POST /api/reset starts a new run" in body["message"]
    wait_for(lambda: held_edit.snapshot().run_id == 1, timeout=0.3)
    assert held_edit.snapshot().run_id == 1 and held_edit.snapshot().done


def test_load_and_pin_keeps_the_users_pin_and_else_pins_the_replaced_run(held_edit, wait_for):
    s = held_edit
    s.pin(0)
    assert s.load_and_pin(study_point(duration=0.3)) == 0
    wait_for(lambda: s.snapshot().run_id == 2, what="the load")
    assert s.pinned().run_id == 0
    s.unpin()
    wait_for(lambda: s.snapshot().done, what="run 2 to end")
    assert s.load_and_pin(study_point(duration=0.2)) == 2 and s.pinned().run_id == 2


def test_post_presets_keeps_the_lineage_and_names_what_the_run_on_screen_did_not_run(held_edit, tmp_path):
    from server.schema.store import UserPresets

    store = UserPresets(tmp_path)
    with TestClient(create_app(held_edit, ApiConfig(store=store)), base_url=API) as client:
        r = client.post("/api/presets", json={"name": "as_run"})
        assert r.status_code == 201 and r.json()["differs_from_run"] == []
        assert client.patch("/api/params", json={"trigger": {"beta0": 0.03}}).status_code == 200  # not run
        r = client.post("/api/presets", json={"name": "edited"})
        assert r.json()["wrote"] == "the configured settings" and r.json()["differs_from_run"] == ["trigger.beta0"]
    assert store.load("edited").description == (
        "derived from fr3_paper_h1 (via study point #226), changed: controller.K, controller.T, controller.gamma1, "
        "controller.omega, simulation.duration, trigger.alpha, trigger.beta0"
    )


def test_a_resume_after_a_reset_of_a_finished_run_runs_the_new_run(live_session, wait_for):
    s = live_session(study_point(duration=0.2), speed=math.inf, start=True)
    wait_for(lambda: s.snapshot().done, what="run 0 to end")
    s.pause()  # the user's pause: a reset alone keeps the new run paused
    s.reset()
    assert s.resume() is True  # the new run is on its way: it runs
    wait_for(lambda: s.snapshot().run_id == 1 and s.snapshot().done, what="run 1 to run to its end")
