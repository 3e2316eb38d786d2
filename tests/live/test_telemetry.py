"""Telemetry to rerun: the rows that go out, the trigger test rebuilt from the record, the .rrd, the pump, the servers."""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import urllib.request
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from server.engine.simulation import Simulation
from server.live import telemetry as tm
from server.schema import load_preset

N_STEPS = 2000  # 0.2 s at dt = 0.1 ms: 1000 monitoring instants (h = 0.2 ms)


@pytest.fixture(scope="module")
def run():
    """A real short run of the hold preset: (record, preset, joint names)."""
    preset = load_preset("iiwa14_hold")
    sim = Simulation(preset, duration=N_STEPS * preset.simulation.dt)
    sim.advance(N_STEPS)
    return sim.record, preset, list(sim.plant.joint_names)


def _trig(preset):
    return dict(alpha=preset.trigger.alpha, beta0=preset.trigger.beta0, T=preset.controller.T)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _port_is_free(port: int) -> bool:
    with socket.socket() as s:
        # SO_REUSEADDR: a TIME_WAIT left by our own probe is not a listener.
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
            s.listen()
            return True
        except OSError:
            return False


# -- which rows go out ---------------------------------------------------------


@pytest.mark.parametrize("dt, stride", [(1e-4, 10), (1e-3, 1), (2e-4, 5), (5e-3, 1)])
def test_decimation_keeps_at_most_1_khz(dt, stride):
    assert tm.decimation_stride(dt) == stride


@pytest.mark.parametrize("splits", [(0, 1000, 2000), (0, 1003, 2000), (0, 7, 999, 1001, 2000), (5, 13, 2000)])
def test_split_pushes_decimate_like_one_push(splits):
    stride = tm.decimation_stride(1e-4)
    pieces = np.concatenate([tm.decimated_indices(a, b, stride) for a, b in zip(splits[:-1], splits[1:])])
    whole = tm.decimated_indices(splits[0], splits[-1], stride)
    np.testing.assert_array_equal(pieces, whole)
    assert np.all(whole % stride == 0) and np.all(np.diff(whole) == stride)
    assert whole[0] >= splits[0] and whole[-1] < splits[-1]


def test_trigger_test_rebuilt_from_the_record_gives_the_loops_events(run):
    """gap >= threshold exactly where the loop transmitted (eq:petc_mechanism); t = 0 is always an event."""
    record, preset, _ = run
    a = record.view()
    n = a["u_c"].shape[1]
    tr = tm.trigger_rows(a["t"][a["mon_idx"]], a["u_c"], a["event"], tm.TriggerCarry.initial(n), **_trig(preset))
    assert a["event"][0]
    assert 0 < a["event"].sum() < record.n_monitor  # some instants did not trigger: the test is not vacuous
    np.testing.assert_array_equal(tr.gap[1:] >= tr.threshold[1:], a["event"][1:])
    # The input held between events is what the loop applied just before each instant.
    u_before = a["u"][a["mon_idx"][1:] - 1]
    held_gap = np.linalg.norm(a["u_c"][1:] - u_before, axis=1)
    np.testing.assert_allclose(tr.gap[1:], held_gap, rtol=0, atol=1e-12)
    t1 = a["t"][a["mon_idx"][1:]]
    beta = preset.trigger.beta0 * np.clip(preset.controller.T - t1, 0.0, None)
    np.testing.assert_allclose(tr.threshold[1:], preset.trigger.alpha * np.linalg.norm(u_before, axis=1) + beta, rtol=1e-12)
    assert tr.event_t.size == a["event"].sum() and tr.iet.size == tr.event_t.size - 1
    np.testing.assert_allclose(tr.iet, np.diff(tr.event_t))


@pytest.mark.parametrize("cuts", [(0, 500, 1000), (0, 1, 333, 334, 1000), (0, 999, 1000)])
def test_trigger_rows_split_into_pushes_equal_one_block(run, cuts):
    record, preset, _ = run
    a = record.view()
    t_mon = a["t"][a["mon_idx"]]
    whole = tm.trigger_rows(t_mon, a["u_c"], a["event"], tm.TriggerCarry.initial(7), **_trig(preset))
    carry, parts = tm.TriggerCarry.initial(7), []
    for m0, m1 in zip(cuts[:-1], cuts[1:]):
        tr = tm.trigger_rows(t_mon[m0:m1], a["u_c"][m0:m1], a["event"][m0:m1], carry, **_trig(preset))
        parts.append(tr)
        carry = tr.carry
    for field in ("gap", "threshold", "event_t", "iet_t", "iet"):
        np.testing.assert_array_equal(np.concatenate([getattr(p, field) for p in parts]), getattr(whole, field), err_msg=field)


# -- through rerun ---------------------------------------------------------------------


def test_rrd_bytes_is_a_complete_rrd_of_the_run(run, read_rrd):
    record, preset, names = run
    data = tm.rrd_bytes(record, preset, names, "run-test-1")
    assert data.startswith(tm.RRD_MAGIC)
    c = read_rrd(data)
    assert (c.application_id, c.recording_id) == (tm.APPLICATION_ID, "run-test-1")
    assert c.n_blueprints == 1
    paths = tm.entity_paths(len(names))
    assert set(paths) <= set(c.series)
    assert set(paths) <= c.static_paths  # every series has its static style

    a = record.view()
    events = int(a["event"].sum())
    t_ev, gap_ev = c.series["trigger/events"]
    assert t_ev.size == events
    np.testing.assert_allclose(t_ev, a["t"][a["mon_idx"][a["event"]]], atol=1e-9)
    assert c.series["trigger/iet"][0].size == events - 1
    assert c.series["torques/j3/u_c"][0].size == record.n_monitor  # monitoring rows are not decimated
    np.testing.assert_array_equal(c.series["torques/j3/u_c"][1], a["u_c"][:, 2])

    keep = tm.decimated_indices(0, record.n_samples, tm.decimation_stride(preset.simulation.dt))
    t_e, e = c.series["errors/e_norm_deg"]
    np.testing.assert_allclose(t_e, a["t"][keep], atol=1e-9)
    np.testing.assert_allclose(e, np.degrees(np.linalg.norm(a["q"][keep] - a["q_ref"][keep], axis=1)))
    np.testing.assert_allclose(c.series["joints/j2/q_hi_deg"][1], [np.degrees(preset.limits.q_hi[1])] * 2)


def test_rerun_draws_angles_in_degrees_as_the_page_does_and_the_record_keeps_rad(run, read_rrd):
    """One unit for angles on every screen: the page's charts draw degrees (``ui/_plots.py``), so rerun does too,
    each angle path ending in its unit; torques and times stay as recorded (N m, s)."""
    record, preset, names = run
    c = read_rrd(tm.rrd_bytes(record, preset, names, "run-units"))
    a = record.view()
    keep = tm.decimated_indices(0, record.n_samples, tm.decimation_stride(preset.simulation.dt))
    for i, k in enumerate(tm.rows._joint_keys(len(names))):
        np.testing.assert_allclose(c.series[f"joints/{k}/q_deg"][1], np.degrees(a["q"][keep, i]), err_msg=k)
        np.testing.assert_allclose(c.series[f"joints/{k}/q_ref_deg"][1], np.degrees(a["q_ref"][keep, i]), err_msg=k)
        np.testing.assert_allclose(c.series[f"joints/{k}/q_lo_deg"][1], np.degrees(preset.limits.q_lo[i]), err_msg=k)
        np.testing.assert_array_equal(c.series[f"torques/{k}/u"][1], a["u"][keep, i], err_msg=k)
    dq_err = np.linalg.norm(a["dq"][keep] - a["dq_ref"][keep], axis=1)
    np.testing.assert_allclose(c.series["errors/de_norm_deg_s"][1], np.degrees(dq_err))
    angle_paths = [p for p in tm.entity_paths(len(names)) if p.startswith(("joints/", "errors/"))]
    assert angle_paths and all(p.endswith(("_deg", "_deg_s")) for p in angle_paths)
    assert not any(p.split("/")[-1] in ("q", "q_ref", "e_norm") for p in c.series)  # no angle left in rad
    assert float(np.abs(a["q"]).max()) < 2 * np.pi  # the record itself stays in rad (SI)


def test_pushes_in_pieces_send_what_one_push_sends(run, read_rrd):
    record, preset, names = run
    whole = read_rrd(tm.rrd_bytes(record, preset, names, "run-whole"))
    stream = tm.RerunStream(grpc_port=0, web_port=0, serve=False)
    try:
        assert stream.start_run("run-pieces", preset, names)
        for (k0, k1), (m0, m1) in [((0, 1003), (0, 501)), ((1003, 1004), (501, 501)), ((1004, N_STEPS), (501, 1000))]:
            assert stream.push(record, k0, k1, m0, m1)
        pieces = read_rrd(stream.drain_rrd())
    finally:
        stream.close()
    assert pieces.recording_id == "run-pieces"
    assert set(pieces.series) == set(whole.series)
    for path in (
        "errors/e_norm_deg",
        "joints/j4/q_deg",
        "torques/j4/u",
        "torques/j4/u_c",
        "trigger/gap",
        "trigger/threshold",
        "trigger/events",
        "trigger/iet",
    ):
        for got, want in zip(pieces.series[path], whole.series[path]):
            np.testing.assert_array_equal(got, want, err_msg=path)


def test_push_never_raises(run, caplog):
    record, preset, names = run
    stream = tm.RerunStream(grpc_port=0, web_port=0, serve=False)
    try:
        with caplog.at_level(logging.WARNING, logger=tm.__name__):
            assert stream.push(record, 0, 10, 0, 5) is False  # before start_run
            assert stream.start_run("run-broken", preset, names)
            broken = type(record)(
                arrays={k: v for k, v in record.arrays.items() if k != "u_c"},
                params={},
                n_samples=record.n_samples,
                n_monitor=record.n_monitor,
            )
            assert stream.push(broken, 0, 100, 0, 50) is False
        assert any("push of rows" in r.getMessage() for r in caplog.records)
        assert stream.push(record, 0, 100, 0, 50) is True  # the stream still works afterwards
    finally:
        stream.close()
    with pytest.raises(ValueError, match="joint_names"):
        tm.RerunStream(grpc_port=0, web_port=0, serve=False).start_run("x", preset, names[:3])


# -- the pump -----------------------------------------------------------------------------


@dataclass
class _Snapshot:
    run_id: int
    record: Any
    n_samples: int
    n_monitor: int
    preset: Any
    joint_names: list


def _wait_for(cond, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


def test_pump_starts_a_new_recording_on_a_new_run_id_and_pushes_only_new_rows(run, read_rrd):
    record, preset, names = run
    stream = tm.RerunStream(grpc_port=0, web_port=0, serve=False)
    lock = threading.Lock()
    state = {"snap": None, "calls": 0}

    def get_snapshot():
        with lock:
            state["calls"] += 1
            if state["calls"] == 2:
                raise RuntimeError("a snapshot that fails once")  # the pump must survive it
            return state["snap"]

    pushes = []
    real_push = stream.push

    def spy_push(rec, k0, k1, m0, m1):
        pushes.append((stream.run_id, k0, k1, m0, m1))
        return real_push(rec, k0, k1, m0, m1)

    stream.push = spy_push  # type: ignore[method-assign]
    pump = tm.TelemetryPump(stream, get_snapshot, period_s=0.01)
    pump.start()
    try:
        assert _wait_for(lambda: state["calls"] >= 3)  # None (no run yet), then the failure: still ticking
        assert stream.run_id is None
        with lock:
            state["snap"] = _Snapshot(7, record, 1000, 500, preset, names)
        assert _wait_for(lambda: pushes and pushes[-1][2] == 1000)
        first_run = stream.run_id
        assert first_run.startswith("run-7-")
        with lock:
            state["snap"] = _Snapshot(7, record, N_STEPS, 1000, preset, names)
        assert _wait_for(lambda: pushes[-1][2] == N_STEPS)
        assert stream.run_id == first_run
        assert [p[1:] for p in pushes] == [(0, 1000, 0, 500), (1000, N_STEPS, 500, 1000)]
        got = read_rrd(stream.drain_rrd())
        assert got.recording_id == first_run
        assert got.series["trigger/events"][0].size == int(record.arrays["event"][:1000].sum())

        with lock:
            state["snap"] = _Snapshot(8, record, 300, 150, preset, names)
        assert _wait_for(lambda: stream.run_id is not None and stream.run_id.startswith("run-8-"))
        assert _wait_for(lambda: pushes[-1][0] == stream.run_id)
        assert pushes[-1][1:] == (0, 300, 0, 150)  # a new run starts from row 0
    finally:
        pump.stop()
        stream.close()
    assert not pump.is_alive()


# -- the servers ---------------------------------------------------------------------------


def _listen_addresses(port: int) -> set[str]:
    """IPv4/IPv6 addresses listening on ``port`` (Linux, from /proc/net/tcp*)."""
    out = set()
    for path in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not os.path.exists(path):
            continue
        with open(path) as f:
            next(f)
            for line in f:
                local, state = line.split()[1], line.split()[3]
                addr, p = local.split(":")
                if state != "0A" or int(p, 16) != port:
                    continue
                if len(addr) == 8:
                    out.add(socket.inet_ntop(socket.AF_INET, bytes.fromhex(addr)[::-1]))
                else:
                    raw = b"".join(bytes.fromhex(addr[i : i + 8])[::-1] for i in range(0, 32, 8))
                    out.add(socket.inet_ntop(socket.AF_INET6, raw))
    return out


def test_serving_answers_http_on_loopback_only_and_close_frees_both_ports(run):
    record, preset, names = run
    grpc_port, web_port = _free_port(), _free_port()
    stream = tm.RerunStream(grpc_port=grpc_port, web_port=web_port)
    try:
        assert stream.grpc_url == f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        assert stream.viewer_url == f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp://127.0.0.1:{grpc_port}/proxy"
        with urllib.request.urlopen(stream.viewer_url, timeout=5) as r:
            assert r.status == 200
            assert b"rerun" in r.read(4096).lower()
        assert not _port_is_free(grpc_port) and not _port_is_free(web_port)
        # Bound to 127.0.0.1, not to every interface.
        if os.path.exists("/proc/net/tcp"):
            assert _listen_addresses(grpc_port) == {"127.0.0.1"}
            assert _listen_addresses(web_port) == {"127.0.0.1"}
        assert stream.start_run("run-served", preset, names)
        assert stream.push(record, 0, 500, 0, 250)
    finally:
        stream.close()
    stream.close()  # idempotent
    assert _wait_for(lambda: _port_is_free(grpc_port) and _port_is_free(web_port), timeout=5.0)


def test_the_threshold_drawn_follows_retunes_of_alpha_and_beta0(read_rrd):
    """After a retune the trigger/threshold series uses the alpha and beta0 in force (param_changes)."""
    from server.engine.simulation import Simulation
    from server.schema import load_preset

    preset = load_preset("iiwa14_hold")
    sim = Simulation(preset, duration=0.2)
    sim.advance(600)
    u_hi = list(preset.limits.u_hi)
    retuned = load_preset(
        "iiwa14_hold",
        ["trigger.alpha=0.3", "trigger.beta0=0.5", f"limits.u_hi=[{u_hi[0] + 10}, {', '.join(map(str, u_hi[1:]))}]"],
    )
    j = sim.retune(retuned)
    sim.advance(600)
    record = sim.record
    a = record.view()
    names = [f"j{i + 1}" for i in range(7)]
    # As the dashboard does: the preset passed is the one in force at the end.
    got = read_rrd(tm.rrd_bytes(record, retuned, names, "retuned"))
    t_lim, lim = got.series["torques/j1/u_hi"]
    t_j = a["t"][a["mon_idx"][j]]
    assert set(lim[t_lim < t_j]) == {u_hi[0]} and set(lim[t_lim >= t_j]) == {u_hi[0] + 10}
    assert np.max(t_lim[t_lim < t_j]) == pytest.approx(t_j - 1e-4)  # the line steps at the retune
    t_thr, thr = got.series["trigger/threshold"]
    t_gap, gap = got.series["trigger/gap"]
    assert t_thr.size == a["mon_idx"].size
    ev = a["event"]
    assert 0 < ev[j:].sum() < ev[j:].size and 0 < ev[1:j].sum() < j - 1  # both parts have both decisions
    np.testing.assert_array_equal(gap[1:] >= thr[1:], ev[1:])  # fails if the threshold ignores the retune
    u_before = a["u"][a["mon_idx"][j:] - 1]
    beta = 0.5 * np.clip(preset.controller.T - t_thr[j:], 0.0, None)
    np.testing.assert_allclose(thr[j:], 0.3 * np.linalg.norm(u_before, axis=1) + beta, rtol=1e-9)


def test_the_pump_does_not_push_a_run_whose_recording_failed_to_start():
    class Stream:
        pushes = 0

        def start_run(self, *a):
            return False

        def push(self, *a):
            Stream.pushes += 1

    class Snap:
        run_id, n_samples, n_monitor, preset, joint_names, record = 0, 10, 5, None, ["j1"], None

    pump = tm.TelemetryPump(Stream(), lambda: Snap)
    pump.tick()
    Snap.n_samples = 20
    pump.tick()
    assert Stream.pushes == 0


def _native_threads() -> int:
    """Threads of this process, rerun's native ones included (Linux /proc)."""
    return len(os.listdir("/proc/self/task"))


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="counts threads in /proc")
@pytest.mark.parametrize("serve", [False, True], ids=["memory-sink", "grpc-server"])
def test_a_run_after_a_run_keeps_no_thread_and_no_layout_behind(run, serve, read_rrd):
    """Issue 9, finding 1: each run's recording (and each .rrd built) used to leave two native threads behind."""
    record, preset, names = run
    grpc_port, web_port = _free_port(), _free_port()
    stream = tm.RerunStream(grpc_port=grpc_port, web_port=web_port, serve=serve)
    try:
        assert stream.start_run("run-0", preset, names)
        assert read_rrd(tm.rrd_bytes(record, preset, names, "dl-0")).n_blueprints == 1
        time.sleep(0.2)
        before = _native_threads()
        for i in range(1, 21):
            assert stream.start_run(f"run-{i}", preset, names)
            assert stream.push(record, 0, 200, 0, 100)
            if i % 4 == 0:  # a download now and then: a full .rrd with its one layout
                contents = read_rrd(tm.rrd_bytes(record, preset, names, f"dl-{i}"))
                assert contents.n_blueprints == 1 and "trigger/events" in contents.series
        time.sleep(0.2)
        assert _native_threads() <= before + 2, "recordings of finished runs keep their threads"
        if not serve:
            assert read_rrd(stream.drain_rrd()).n_blueprints == 1  # the live run still has its layout
    finally:
        stream.close()


def test_the_live_stream_leaves_no_static_data_per_run(run, monkeypatch, read_rrd):
    """Issue 9, finding 1 (the rerun child): rerun's server never drops static data, and every run sent its
    styles and its layout as static data, so the viewer server grew by ~0.3 MB a run past its memory limit."""
    record, preset, names = run
    stream = tm.RerunStream(grpc_port=0, web_port=0, serve=False)
    try:
        for i in range(2):
            assert stream.start_run(f"run-{i}", preset, names)
            assert stream.push(record, 0, 500, 0, 250)
        live = read_rrd(stream.drain_rrd())
    finally:
        stream.close()
    # Only the recording's name and start (rerun's own, a few kB): styles are data at t = 0, dropped with the run.
    assert live.static_paths == frozenset({"__properties"}), live.static_paths
    assert "errors/e_norm_deg" in live.series and live.n_blueprints == 1
    assert set(tm.entity_paths(len(names))) <= read_rrd(tm.rrd_bytes(record, preset, names, "file")).static_paths

    sent = []
    real = tm.stream.rerun_bindings.connect_grpc
    monkeypatch.setattr(
        tm.stream.rerun_bindings, "connect_grpc", lambda **kw: (sent.append(kw["default_blueprint"] is not None), real(**kw))
    )
    served = tm.RerunStream(grpc_port=_free_port(), web_port=_free_port())
    try:
        for i in range(3):
            assert served.start_run(f"run-{i}", preset, names)
    finally:
        served.close()
    assert sent == [True, False, False], "the layout goes with the first run only"


def test_the_viewer_opens_on_the_simulation_timeline_following_the_newest_row():
    """rerun's default timeline (log_time) holds none of the run's rows: the layout names ours."""
    bp = tm.layout._blueprint(7)
    tp = bp.time_panel
    assert tp.timeline == tm.TIMELINE == "sim_time"
    assert tp.play_state == "following" and tp.state == "collapsed"  # the simplified panel, as with collapse_panels
