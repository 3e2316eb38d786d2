"""`petc serve`'s parts together: every port on loopback, all freed at stop."""

from __future__ import annotations

import os
import socket
import time

import httpx
import pytest

from server.presets import load_preset
from server.serve import DashboardServer, PortError, ServeConfig, free_port_block, port_problem
from server.telemetry import RRD_MAGIC, read_rrd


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
def test_every_part_listens_on_loopback_and_stop_frees_every_port(tmp_path):
    base = free_port_block(4)
    server = DashboardServer(load_preset("iiwa14_hold"), ServeConfig(port=base, presets_dir=tmp_path))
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
    assert not server.session._thread


def test_a_taken_port_is_refused_before_anything_starts(tmp_path):
    base = free_port_block(4)
    with socket.socket() as s:
        s.bind(("127.0.0.1", base + 2))
        s.listen()
        server = DashboardServer(load_preset("iiwa14_hold"), ServeConfig(port=base, presets_dir=tmp_path))
        with pytest.raises(PortError, match="--rerun-port"):
            server.start()
    assert server.session is None
