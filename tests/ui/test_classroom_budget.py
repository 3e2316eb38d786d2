"""What the classroom's shared budget shows: serve's start message, the page's note, the instructor's rate column."""

from __future__ import annotations

import dataclasses
import re

from server.cli import main
from server.live.session import LiveSession
from server.schema import load_preset
from ui.app import DashboardServer, free_port_block
from ui.instructor import table_markdown
from ui.panels.run import status_markdown


def _snapshot(rate: float, *, paused: bool = False):
    with LiveSession(load_preset("iiwa14_hold", ["simulation.duration=0.5"]), paused=True) as s:
        snap = s.snapshot()
    return dataclasses.replace(snap, rate=rate, paused=paused)


def test_the_page_says_when_the_budget_slows_the_run_and_only_then():
    md = status_markdown(_snapshot(0.4), None)
    assert "running at 0.4x: more seats than this machine holds at real time" in md
    assert "more seats" not in status_markdown(_snapshot(1.0), None)
    assert "more seats" not in status_markdown(_snapshot(0.4, paused=True), None)  # a paused run is not slowed


def _row(**kw):
    row = {
        "code": "K7MQ2X",
        "preset": "iiwa14_paper",
        "run_id": 0,
        "t": 1.0,
        "state": "running",
        "transmission_pct": 6.0,
        "max_rmse_q_deg": 0.01,
        "breaches": 0,
        "violations": 0,
        "clients": 1,
        "last_change": None,
        "message": "",
        "rtf": 0.42,
        "rate": 0.43,
    }
    return row | kw


def test_the_instructors_table_shows_each_seats_rate():
    md = table_markdown([_row(), _row(code="ABCDEF", rtf=1.0, rate=1.0), _row(code="PAUSED", state="paused")])
    assert "| rate |" in md.splitlines()[0]
    lines = {line.split("|")[1].strip(): line for line in md.splitlines()[2:]}
    assert "| 0.42x (slowed) |" in lines["K7MQ2X"]
    assert "| 1.00x |" in lines["ABCDEF"]
    assert "| – |" in lines["PAUSED"]
    assert all(line.count("|") == md.splitlines()[0].count("|") for line in md.splitlines())


def test_serve_classroom_says_what_a_seat_costs_and_how_many_hold_real_time(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(DashboardServer, "serve_forever", lambda self: self.stop())
    base = free_port_block(4)
    args = ["serve", "--preset", "iiwa14_paper", "--classroom", "--no-rerun", "--port", str(base), "--api-port", str(base + 1)]
    spill = tmp_path / "records"
    assert main([*args, "--presets-dir", str(tmp_path), "--spill-dir", str(spill)]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.strip().startswith("each seat"))
    m = re.search(r"iiwa14_paper: (\d+\.\d+) cores at 1x; this machine holds about (\d+) seats at real time", line)
    assert m, line
    cost, held = float(m.group(1)), int(m.group(2))
    assert 0 < cost < 1 and abs(held - 0.6 / cost) <= 1  # the budget's cores over the cost (3 decimals shown)
    assert re.search(
        r"a 10-s run holds \d+ MB \(a seat at most \d+ MB, 40 seats in half the free disk: runs up to [\d.]+ s\); "
        rf"records spill to {re.escape(str(spill))} \(\d+ GB free\), not memory",
        line,
    ), line
    assert spill.is_dir() and not any(spill.iterdir())  # the seats' files are unlinked once mapped
