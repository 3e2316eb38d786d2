"""REST /api/tune: a background study of the configured settings, its progress and front, stop, and a point
loaded as a new run with the replaced run pinned as A; bad bodies name the field and start nothing."""

from __future__ import annotations

import math

import pytest
from fastapi.testclient import TestClient

from server.live.api import ApiConfig, create_app
from server.schema import load_preset
from server.studies.tune import TuneJob

API = "http://127.0.0.1:8081"


@pytest.fixture
def client(live_session, tmp_path):
    session = live_session(load_preset("fr3_paper_h1", ["simulation.duration=5"]), speed=math.inf, start=True)
    job = TuneJob(tmp_path / "tune", jobs=1, nice=0)
    with TestClient(create_app(session, ApiConfig(tune=job)), base_url=API) as c:
        yield c, session, job
    job.stop()


def _problems(r) -> str:
    d = r.json()["detail"]
    return d["message"] + " " + " ".join(d.get("problems", []))


@pytest.mark.parametrize(
    ("body", "says"),
    [
        ({"trials": 1}, "trials"),
        ({"trials": 10, "fields": ["trigger.alpah"]}, "fields"),
        ({"objectives": ["transmission", "speed"]}, "objectives"),
        ({"space": {"trigger.alpha": [0.01, 2.0]}}, "trigger.alpha: [0.01, 2] is outside the allowed range (0, 1)"),
        ({"trials": 10, "extra": 1}, "extra"),
        ({"max_rmse": "0x"}, "max_rmse '0x': the multiple is outside [1, 1e6]"),
        ({"max_rmse": -1.0}, "max_rmse"),
        ({"duration": 3.0}, "duration = 3 s ends before T = 4 s"),
        ({"scenario": {"simulation.noise.dq_std": 5.0}}, "scenario: "),
        ({"fields": ["trigger.alpha"], "scenario": {"trigger.alpha": 0.1}}, "trigger.alpha is searched by the study"),
    ],
)
def test_a_bad_body_names_the_field_and_starts_nothing(client, body, says) -> None:
    c, _, job = client
    r = c.post("/api/tune", json=body)
    assert r.status_code == 422 and says in _problems(r)
    assert c.get("/api/tune").json()["state"] == "idle" and not job.running
    assert not (job.root.exists() and any(job.root.iterdir()))  # no half-written study


def test_a_study_runs_its_front_grows_a_point_loads_and_the_old_run_is_pinned(client, wait_for) -> None:
    c, session, job = client
    r = c.post("/api/tune", json={"fields": ["trigger.alpha", "trigger.h"], "trials": 8, "population": 4, "seed": 3})
    assert r.status_code == 202 and r.json()["state"] == "running" and r.json()["total"] == 8
    assert c.post("/api/tune", json={"trials": 4}).status_code == 409  # one study at a time
    st = wait_for(lambda: (s := c.get("/api/tune").json())["state"] == "done" and s, timeout=120.0, what="the study done")
    assert st["done"] == st["trials"] == 8 and st["front"] and st["fields"] == ["trigger.alpha", "trigger.h"]
    tx = [p["transmission"] for p in st["front"]]
    assert tx == sorted(tx)  # sorted along the first objective
    assert st["start"]["number"] == 0  # trial 0: the configured settings as they are
    out = job.status()["out"]
    assert out and (job.root / out.rsplit("/", 1)[-1] / "pareto.png").exists()
    point = st["front"][0]
    wait_for(lambda: session.snapshot().n_samples > 0, what="the live run has samples")
    before = session.snapshot().run_id
    r = c.post(f"/api/tune/trials/{point['number']}/load")
    assert r.status_code == 200 and r.json()["pinned"] == before
    assert c.get("/api/pin").json()["pinned"]["run_id"] == before
    got = c.get("/api/params").json()
    assert got["trigger"]["alpha"] == point["settings"]["trigger.alpha"]
    assert got["trigger"]["h"] == pytest.approx(point["settings"]["trigger.h_steps"] * 1e-3)
    assert c.post("/api/tune/trials/999/load").status_code == 404


def test_delete_stops_the_study_and_keeps_what_finished(client, wait_for) -> None:
    c, _, job = client
    assert c.post("/api/tune", json={"fields": ["trigger.alpha"], "trials": 400, "population": 4}).status_code == 202
    wait_for(lambda: c.get("/api/tune").json()["done"] >= 2, timeout=120.0, what="two trials done")
    r = c.delete("/api/tune")
    assert r.status_code == 200 and r.json()["stopped"] is True
    st = wait_for(
        lambda: (s := c.get("/api/tune").json())["state"] not in ("running", "stopping") and s, timeout=60.0, what="stopped"
    )
    assert st["state"] == "stopped" and 2 <= st["trials"] < 400
    assert c.delete("/api/tune").json()["stopped"] is False


def test_no_tuner_answers_404(live_session) -> None:
    session = live_session("iiwa14_hold")
    with TestClient(create_app(session, ApiConfig()), base_url=API) as c:
        r = c.get("/api/tune")
        assert r.status_code == 404 and "no tuner" in r.json()["detail"]["message"]


def test_a_study_with_a_cap_a_noise_scenario_and_a_run_length_as_petc_tune_takes_them(client, wait_for) -> None:
    c, _, job = client
    body = {
        "fields": ["trigger.alpha", "trigger.h", "controller.K"],
        "space": {"trigger.alpha": [0.005, 0.9], "trigger.h": [0.001, 0.02], "controller.K": [0.05, 2]},
        "trials": 10,
        "population": 5,
        "max_rmse": 0.2,
        "scenario": {"simulation.noise.dq_std": 0.001},
        "duration": 4.5,
    }
    assert c.post("/api/tune", json=body).status_code == 202
    st = wait_for(lambda: (s := c.get("/api/tune").json())["state"] == "done" and s, timeout=120.0, what="the study done")
    assert st["max_rmse"] == 0.2 and st["max_rmse_text"] == "max RMSE 0.2 deg" and st["duration"] == 4.5
    assert st["noise"] is True and st["paper_note"] == ""  # a noisy study: the paper's robot point needs no note
    assert st["scenarios"] == [{"name": "scenario", "values": {"simulation.noise.dq_std": 0.001}}]
    assert st["units"] == {"transmission": "%", "rmse": "deg"}
    trials = c.get("/api/tune/trials").json()
    assert len(trials) == st["trials"] == 10
    assert all(t["rmse"] <= 0.2 for t in trials if t["feasible"])
    assert any(t["state"] == "COMPLETE" and t["rmse"] > 0.2 and "rmse_over_cap" in t["violated"] for t in trials)
    assert {p["number"] for p in st["front"]} <= {t["number"] for t in trials if t["feasible"]}
    assert st["selected"] in {p["number"] for p in st["front"]}
    start_rmse = st["start"]["rmse"]
    below = [p for p in st["front"] if p["rmse"] <= start_rmse]
    assert below  # the start is feasible: it, or a point dominating it, is on the front
    assert st["selected"] == min(below, key=lambda p: p["transmission"])["number"]  # the lowest transmission there
    if st["importances"] is not None:
        assert set(st["importances"]) == {"front", "transmission", "rmse"}
        assert sum(st["importances"]["rmse"].values()) == pytest.approx(1.0)
    point = job.preset_of(st["front"][0]["number"])
    assert point.simulation.duration == 4.5 and point.simulation.noise.dq_std == 0.0  # the scenario is not the point


def test_the_default_cap_is_ten_times_the_starting_points_rmse(client, wait_for) -> None:
    c, _, _ = client
    assert c.post("/api/tune", json={"fields": ["trigger.alpha"], "trials": 4, "population": 3}).status_code == 202
    st = wait_for(lambda: (s := c.get("/api/tune").json())["state"] == "done" and s, timeout=120.0, what="the study done")
    assert st["max_rmse"] == pytest.approx(10 * st["start"]["rmse"])
    assert st["max_rmse_text"].endswith("(10x the starting point's)")
    assert st["paper_note"] and "measured on the robot" in st["paper_note"]  # fr3, no noise
