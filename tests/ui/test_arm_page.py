"""The page over a session that drives a real arm (a stand-in: ``tests/live/test_arm_session.PacedArm``)."""

from __future__ import annotations

import pytest
import viser

from server.live.session import ArmMode, LiveSession
from server.schema import load_preset

from ..live.test_arm_session import PacedArm


@pytest.fixture
def session():
    preset = load_preset("fr3_paper_h1", ["simulation.duration=5", "initial.offset=0.05"])
    s = LiveSession(preset, arm=ArmMode(PacedArm(preset), name="stand-in FR3", twin=False), paused=True)
    yield s
    s.stop()


def test_the_banner_follows_the_arm_and_the_stop_button_ends_its_motion(dash, session, wait_for):
    run = dash.panels.run
    assert run.arm is not None and run.arm.stop_btn.label == "STOP THE ARM" and run.arm.stop_btn.color == "red"
    dash.update_once(force=True)
    assert 'data-arm-state="connected"' in run.arm.banner.content and "not moving" in run.arm.banner.content
    assert run.pause_btn.label == "Start" and not run.step_btn.visible and not run.speed.visible
    session.start()
    session.resume()
    wait_for(lambda: session.snapshot().arm.state == "moving" and session.snapshot().t > 0.05, timeout=60.0)
    dash.update_once(force=True)
    assert 'data-arm-state="moving"' in run.arm.banner.content and "A REAL ARM IS MOVING" in run.arm.banner.content
    assert run.pause_btn.label == "Pause (ends the motion)" and dash.error_text == ""
    btn = run.arm.stop_btn
    for cb in btn._impl.update_cb:  # the button's click, as viser calls it
        cb(viser.GuiEvent(client=None, client_id=None, target=btn))
    wait_for(lambda: session.snapshot().arm.state == "stopped", what="the stop")
    dash.update_once(force=True)
    assert "reason: stop button" in run.arm.banner.content and run.pause_btn.label == "Start"
