"""`petc serve`'s parts together: every port on loopback, all freed at stop."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

import httpx
import pytest

from server.live.telemetry import RRD_MAGIC
from server.schema import load_preset
from ui.app import DashboardServer, PortError, ServeConfig, free_port_block, port_problem


def _listeners(port: int) -> set[str]:
    """Addresses listening on TCP ``port`` (Linux /proc/net/tcp*)."""
    out = set()
    for path, fam in (("/proc/net/tcp", socket.AF_INET), ("/proc/net/tcp6", socket.AF_INET6)):
        if not os.path.exists(path):
            continue
        with open(path) as f:
            next(f)
            for line in f:
                fields = line.split()
                addr, p = fields[1].split(":")
                if fields[3] == "0A" and int(p, 16) == port:
                    raw = bytes.fromhex(addr)
                    raw = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
                    out.add(socket.inet_ntop(fam, raw))
    return out


@pytest.mark.skipif(not os.path.exists("/proc/net/tcp"), reason="reads /proc/net/tcp")
def test_every_part_listens_on_loopback_and_stop_frees_every_port(tmp_path, read_rrd):
    base = free_port_block(4)
    # A run longer than the test (iiwa14_hold's 6 s could end before the requests below on a loaded machine).
    server = DashboardServer(load_preset("iiwa14_hold", ["simulation.duration=60"]), ServeConfig(port=base, presets_dir=tmp_path))
    urls = server.start()
    try:
        health = httpx.get(urls["api"] + "/health", timeout=10).json()
        assert set(health["urls"]) >= {"dashboard", "api", "docs", "rerun_viewer", "rerun_grpc"}
        assert httpx.get(urls["dashboard"], timeout=10).status_code == 200
        for port in range(base, base + 4):
            assert _listeners(port) == {"127.0.0.1"}, port
        t0 = server.session.snapshot().t
        time.sleep(0.3)
        assert server.session.snapshot().t > t0
        rrd = httpx.get(urls["api"] + "/run.rrd", timeout=30)
        assert rrd.status_code == 200 and rrd.content[:4] == RRD_MAGIC
        contents = read_rrd(rrd.content)
        assert "trigger/events" in contents.series and contents.n_blueprints == 1
    finally:
        server.stop()
    deadline = time.monotonic() + 10
    while any(port_problem("127.0.0.1", p) for p in range(base, base + 4)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert [port_problem("127.0.0.1", p) for p in range(base, base + 4)] == [None] * 4
    assert not server.session.thread_alive


def test_a_taken_port_is_refused_before_anything_starts(tmp_path):
    base = free_port_block(4)
    with socket.socket() as s:
        s.bind(("127.0.0.1", base + 2))
        s.listen()
        server = DashboardServer(load_preset("iiwa14_hold"), ServeConfig(port=base, presets_dir=tmp_path))
        with pytest.raises(PortError, match="--rerun-port"):
            server.start()
    assert server.session is None


def _viewer_pids(port: int) -> list[int]:
    """PIDs of rerun viewer servers whose gRPC port is ``port`` (Linux /proc)."""
    out = []
    for entry in os.scandir("/proc"):
        if entry.name.isdigit():
            try:
                with open(f"/proc/{entry.name}/cmdline", "rb") as f:
                    argv = f.read().split(b"\0")
            except OSError:
                continue
            if b"--serve-web" in argv and str(port).encode() in argv:
                out.append(int(entry.name))
    return out


def _serve(base: int, presets_dir) -> subprocess.Popen:
    cmd = [
        sys.executable,
        "-m",
        "server.cli",
        "serve",
        "--preset",
        "iiwa14_hold",
        "--port",
        str(base),
        "--presets-dir",
        str(presets_dir),
    ]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1"))


def _healthy(base: int, proc: subprocess.Popen, timeout: float = 120.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            if httpx.get(f"http://127.0.0.1:{base + 1}/api/health", timeout=2).status_code == 200:
                return True
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    return False


def _gone(pids, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not any(os.path.exists(f"/proc/{p}") and _state(p) != "Z" for p in pids):
            return True
        time.sleep(0.05)
    return False


def _state(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[1].split()[0].decode()
    except OSError:
        return "gone"


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="reads /proc")
def test_sigkill_of_petc_serve_leaves_no_viewer_and_the_next_one_starts_on_the_same_ports(tmp_path):
    """Issue 9, finding 3: the rerun child outlived a SIGKILLed server and kept both its ports."""
    base = free_port_block(4)
    first = _serve(base, tmp_path)
    second = None
    try:
        assert _healthy(base, first), first.stdout.read1().decode() if first.stdout else ""
        viewers = _viewer_pids(base + 2)
        assert viewers, "the first server runs a rerun viewer server"
        first.kill()
        first.wait(10)
        second = _serve(base, tmp_path)  # at once, same ports
        assert _gone(viewers), f"the killed server's viewer server {viewers} is still running"
        assert _healthy(base, second), second.stdout.read1().decode() if second.stdout else ""
        assert httpx.get(f"http://127.0.0.1:{base + 3}/", timeout=5).status_code == 200  # the new viewer
    finally:
        for p in (first, second):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(20)
                except subprocess.TimeoutExpired:
                    p.kill()
    assert _gone(_viewer_pids(base + 2))


@pytest.mark.parametrize("signals", [1, 4])
def test_more_sigterms_while_petc_serve_stops_change_nothing(tmp_path, signals):
    """A second SIGTERM (or Ctrl+C) while the server stopped raised KeyboardInterrupt inside its stop: a
    traceback, and a status of a process killed by a signal. Now any further one is ignored: the same quiet stop
    and exit status 0 as for one."""
    base = free_port_block(4)
    proc = _serve(base, tmp_path)
    try:
        assert _healthy(base, proc), proc.stdout.read1().decode() if proc.stdout else ""
        for gap_s in (0.0, 0.05, 0.3, 1.0)[:signals]:  # during the stop, and during the interpreter's exit
            time.sleep(gap_s)
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = out.decode(errors="replace")
    assert "Traceback" not in text and "KeyboardInterrupt" not in text, text[-3000:]
    assert proc.returncode == 0 and text.rstrip().endswith("petc serve: stopped"), (proc.returncode, text[-1000:])
    assert [port_problem("127.0.0.1", p) for p in range(base, base + 4)] == [None] * 4


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="reads /proc")
def test_a_viewer_left_by_a_dead_dashboard_is_replaced_and_one_of_a_live_dashboard_is_not(tmp_path):
    """A stale viewer server (from a server that died before this fix, say) is recognised by its parent's pid and start time."""
    from server.live.telemetry import viewer as tm

    base = free_port_block(4)
    exe = tm._rerun_cli()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    for parent_key, replaced in ((f"{dead.pid}:12345", True), (tm._process_key(os.getpid()), False)):
        env = dict(tm._private_rerun_env(exe), **{tm._PARENT_ENV: parent_key})
        orphan = subprocess.Popen(
            [exe, "--serve-web", "--bind", "127.0.0.1", "--port", str(base + 2), "--web-viewer-port", str(base + 3)],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            deadline = time.monotonic() + 30
            while port_problem("127.0.0.1", base + 3) is None and time.monotonic() < deadline:
                time.sleep(0.05)
            server = DashboardServer(load_preset("iiwa14_hold"), ServeConfig(port=base, presets_dir=tmp_path, ui=False))
            if replaced:
                server.start()
                try:
                    assert orphan.wait(5) is not None
                    assert httpx.get(f"http://127.0.0.1:{base + 1}/api/health", timeout=5).status_code == 200
                finally:
                    server.stop()
            else:
                with pytest.raises(PortError, match="--rerun-port"):
                    server.start()
                assert orphan.poll() is None, "a live dashboard's viewer server must be left alone"
        finally:
            orphan.kill()
            orphan.wait()


def test_the_page_and_its_websocket_refuse_other_sites_and_foreign_hosts(tmp_path):
    """Finding 4: the viser websocket accepted any Origin (a page of evil.example received the scene)."""
    import viser
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    base = free_port_block(4)
    config = ServeConfig(port=base, presets_dir=tmp_path, rerun=False, allowed_hosts=("lab-pc.local",))
    # A run longer than the test: iiwa14_hold's 6 s could end (and read as paused) before the pause below.
    server = DashboardServer(load_preset("iiwa14_hold", ["simulation.duration=60"]), config)
    server.start()
    page, ws = f"http://127.0.0.1:{base}/", f"ws://127.0.0.1:{base}"
    proto = [f"viser-v{viser.__version__}"]
    try:
        assert httpx.get(page, timeout=10).status_code == 200
        r = httpx.get(page, headers={"Host": f"evil.example:{base}"}, timeout=10)
        assert r.status_code == 403 and "Host" in r.text
        assert httpx.get(page, headers={"Host": f"lab-pc.local:{base}"}, timeout=10).status_code == 200  # --allowed-host
        assert (
            httpx.get(f"http://127.0.0.1:{base + 1}/api/health", headers={"Host": "lab-pc.local"}, timeout=10).status_code == 200
        )
        for origin in ("http://evil.example", "null", f"http://evil.example:{base}"):
            with pytest.raises(InvalidStatus) as info:
                connect(ws, origin=origin, subprotocols=proto, open_timeout=10)
            assert info.value.response.status_code == 403, origin
        with connect(ws, origin=f"http://127.0.0.1:{base}", subprotocols=proto, open_timeout=10) as c:
            assert c.recv(timeout=10)  # the scene: viser talks to its own page
        with connect(ws, origin=f"http://localhost:{base}", subprotocols=proto, open_timeout=10):
            pass
        r = httpx.post(f"http://127.0.0.1:{base + 1}/api/pause", headers={"Origin": "http://evil.example"}, timeout=10)
        assert r.status_code == 403 and not server.session.snapshot().paused
    finally:
        server.stop()


def test_a_free_port_block_lies_below_the_ports_of_outgoing_connections() -> None:
    """A block from the ephemeral range could be taken by any outgoing connection before the dashboard binds it."""
    from ui.app import _ephemeral_low

    low = _ephemeral_low()
    for _ in range(20):
        p = free_port_block(4)
        assert p + 3 < low
        assert all(port_problem("127.0.0.1", q) is None for q in range(p, p + 4))
