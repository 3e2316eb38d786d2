"""The status line and the verdict at ``status_hz``: one verdict read per frame for the Run folder and the scene label."""

from __future__ import annotations

import time

import pytest

from server.live.session import LiveSession
from ui.dashboard import Dashboard


@pytest.fixture
def session(live_session):
    return live_session("iiwa14_hold", start=True, speed=5.0)


def _count_health(monkeypatch: pytest.MonkeyPatch, session: LiveSession) -> list[int]:
    calls = [0]
    read = session.health

    def counted():
        calls[0] += 1
        return read()

    monkeypatch.setattr(session, "health", counted)
    return calls


def test_one_verdict_read_serves_the_run_folder_and_the_label(server, session, monkeypatch) -> None:
    d = Dashboard(server, session, status_hz=5.0, idle_without_clients=False)
    calls = _count_health(monkeypatch, session)
    while session.snapshot().n_samples == 0:
        time.sleep(0.01)
    d.update_once(force=True)  # both due: the status line and the label draw the one verdict
    assert calls[0] <= 1  # none when the one read as the page was built is younger than a period
    run, label = d.panels.run.verdict_md.content, d.panels.scene.arm._label_text
    level = session.health().level
    assert level in run and level.upper() in label or (level == "green" and "HEALTHY" in label)


def test_status_and_label_drawn_at_status_hz(server, session, monkeypatch) -> None:
    d = Dashboard(server, session, scene_hz=50.0, status_hz=2.0, idle_without_clients=False)
    assert d.panels.run.period_s == pytest.approx(0.5)
    calls = _count_health(monkeypatch, session)
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < 1.2:  # up to 60 frames of the scene in 1.2 s, 3 periods of the status
        d.refresh_frame()
        time.sleep(0.02)
    assert d.frames >= 30
    assert 2 <= calls[0] <= 6, calls[0]  # at most one read each for the Run folder and the label per period


def test_the_verdict_is_read_once_a_period_when_the_folder_and_the_label_fall_in_different_frames(
    server, session, monkeypatch
) -> None:
    d = Dashboard(server, session, scene_hz=50.0, status_hz=2.0, idle_without_clients=False)
    calls = _count_health(monkeypatch, session)
    while session.snapshot().n_samples == 0:
        time.sleep(0.01)
    d.update_once(force=True)
    d.panels.scene._next_label = time.perf_counter() + 0.25  # its own timer: half a period after the Run folder
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < 1.2:
        d.refresh_frame()
        time.sleep(0.02)
    assert d.frames >= 30 and session.snapshot().run_id == d.panels.scene._run_id
    assert calls[0] <= 4, calls[0]  # the first, then one a period (0.5 s); one each for the two would be 6


def test_a_paused_runs_new_snapshot_is_read_at_once(server, session, monkeypatch, wait_for) -> None:
    d = Dashboard(server, session, status_hz=2.0, idle_without_clients=False)
    while session.snapshot().n_samples == 0:
        time.sleep(0.01)
    session.pause()
    wait_for(lambda: session.snapshot().paused)
    d.update_once(force=True)
    calls = _count_health(monkeypatch, session)
    before = session.snapshot().n_samples
    session.step()
    wait_for(lambda: session.snapshot().n_samples > before)
    d.update_once(force=True)  # well inside the period: a step while paused is shown at once
    assert calls[0] == 1


def test_the_concepts_values_follow_the_status_rate_in_the_classroom(server, session) -> None:
    from ui.panels.concepts import CONCEPTS_PERIOD_S

    assert Dashboard(server, session, status_hz=2.0, idle_without_clients=False).concepts.period_s == pytest.approx(0.5)
    single = Dashboard(server, session, idle_without_clients=False)  # 5 Hz: as often as before
    assert single.concepts.period_s == pytest.approx(CONCEPTS_PERIOD_S)
