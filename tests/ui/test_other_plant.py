"""The page over a live session whose plant is not MuJoCo's: every panel draws it as it draws a MuJoCo run."""

from __future__ import annotations

import math

import pytest

from server.schema import load_preset


@pytest.fixture
def session(live_session, logged_plants):
    return live_session(load_preset("iiwa14_hold", ["simulation.duration=0.3"]), plant=logged_plants, speed=math.inf)


def test_every_panel_draws_a_run_on_another_plant(dash, session, logged_plants, wait_for):
    session.start()
    wait_for(lambda: session.snapshot().done, what="the run on the other plant to end")
    wait_for(lambda: session.runs.list(), what="the run to be kept")
    dash.update_once(force=True)
    assert dash.error_text == ""  # no panel failed
    snap = session.snapshot()
    status = dash.panels.run.status_md.content
    assert f"**events: {snap.events}**" in status and "**done**" in status
    assert "waiting for the first samples" not in dash.panels.metrics.md.content
    assert dash.panels.scene.arm is not None and session.plant_model is logged_plants.built[0].model
