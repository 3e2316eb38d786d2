"""The ``petc`` command line: listing, simulating, and bad input."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from server.cli import main
from server.schema import list_presets


def run_cli(*args):
    """Run the CLI in a subprocess, as a user would (so a traceback would show)."""
    return subprocess.run([sys.executable, "-m", "server.cli", *args], capture_output=True, text=True, timeout=300)


def test_presets_lists_one_line_each(capsys):
    assert main(["presets"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    names = [n for n, _ in list_presets()]
    assert len(lines) == len(names)
    for line, name in zip(lines, names):
        assert line.startswith(name)
    assert {"iiwa14_paper", "fr3_paper_h1", "fr3_paper_h2", "fr3_paper_h1_payload", "fr3_paper_h2_payload"} <= set(names)


def test_simulate_json_has_the_documented_keys(capsys, tmp_path):
    out = tmp_path / "run.npz"
    assert (
        main(
            [
                "simulate",
                "--preset",
                "fr3_paper_h2",
                "--duration",
                "0.3",
                "--json",
                "--out",
                str(out),
                "--set",
                "trigger.alpha=0.05",
            ]
        )
        == 0
    )
    d = json.loads(capsys.readouterr().out)
    for k in (
        "transmission_pct",
        "events",
        "samples",
        "monitoring_instants",
        "iet_min_s",
        "iet_mean_s",
        "iet_max_s",
        "rmse_q_deg",
        "rmse_dq_deg_s",
        "violations",
        "barrier_breaches",
        "actuator_clips",
        "wall_s",
        "sim_s",
    ):
        assert k in d, k
    assert set(d["violations"]) >= {"q", "dq", "u"}
    assert len(d["rmse_q_deg"]) == len(d["rmse_dq_deg_s"]) == 7
    assert d["samples"] == 300 and d["monitoring_instants"] == 150
    assert d["transmission_pct"] == pytest.approx(100 * d["events"] / 300)
    with np.load(out) as z:
        assert json.loads(str(z["params"]))["trigger"]["alpha"] == 0.05
        assert z["u"].shape == (300, 7)


def test_simulate_table_shows_the_papers_figures(capsys):
    assert main(["simulate", "--preset", "fr3_paper_h1", "--duration", "0.2"]) == 0
    text = capsys.readouterr().out
    assert "paper" in text and "80.83" in text and "transmission" in text


@pytest.mark.parametrize(
    "args, needles",
    [
        (["--preset", "no_such_preset"], ["no_such_preset", "iiwa14_paper", "fr3_paper_h1"]),
        (["--preset", "iiwa14_paper", "--set", "trigger.alpha=1.5"], ["trigger.alpha", "1.5", "(0, 1)"]),
        (["--preset", "iiwa14_paper", "--set", "trigger.beta0=0"], ["trigger.beta0", "(0, 1)"]),
        (["--preset", "iiwa14_paper", "--set", "trigger.h=0.00015"], ["trigger.h", "multiple", "0.0001"]),
        (["--preset", "iiwa14_paper", "--set", "controller.rho=-3"], ["controller.rho", "-3"]),
        (["--preset", "iiwa14_paper", "--set", "controller.rhoo=3"], ["controller.rhoo", "rho"]),
        (["--preset", "iiwa14_paper", "--set", "nonsense"], ["nonsense"]),
        (["--preset", "iiwa14_paper", "--duration", "-1"], ["--duration", "(0, 3600]"]),
    ],
)
def test_bad_input_gets_a_message_and_exit_2(args, needles):
    r = run_cli("simulate", *args)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    for s in needles:
        assert s in r.stderr, (s, r.stderr)


def test_malformed_and_unknown_key_files(tmp_path):
    bad = tmp_path / "broken.yaml"
    bad.write_text("name: broken\ncontroller: {K: [1, 2\n")
    r = run_cli("simulate", "--preset", str(bad))
    assert r.returncode == 2 and "Traceback" not in r.stderr and "broken.yaml" in r.stderr and "line" in r.stderr
    from server.schema import load_preset

    text = load_preset("iiwa14_hold").to_yaml().replace("trigger:\n", "trigger:\n  gain: 3\n", 1)
    extra = tmp_path / "extra.yaml"
    extra.write_text(text)
    r = run_cli("simulate", "--preset", str(extra))
    assert r.returncode == 2 and "trigger.gain" in r.stderr and "Traceback" not in r.stderr


class _FakeTTY:
    def __init__(self):
        self.text = ""

    def isatty(self):
        return True

    def write(self, s):
        self.text += s

    def flush(self):
        pass


def test_progress_bar_only_on_a_terminal_and_only_for_long_runs():
    from server.cli.common import _Progress

    tty = _FakeTTY()
    bar = _Progress("run", after_s=0.0, stream=tty)
    bar(0.5)
    bar(1.0)
    bar.close()
    assert "50.0%" in tty.text and "100.0%" in tty.text and tty.text.endswith("\n")
    quick = _FakeTTY()
    bar = _Progress("run", after_s=60.0, stream=quick)
    bar(1.0)
    bar.close()
    assert quick.text == ""
    import io

    pipe = io.StringIO()
    bar = _Progress("run", after_s=0.0, stream=pipe)
    bar(1.0)
    assert pipe.getvalue() == ""


@pytest.mark.parametrize(
    "args, needles",
    [
        (["--port", "99999"], ["--port", "1-65535"]),
        (["--api-port", "http"], ["--api-port", "1-65535"]),
        (["--speed", "500"], ["--speed", "0.1-100", "max"]),
        (["--preset", "no_such_preset"], ["no_such_preset", "iiwa14_paper"]),
        (["--set", "trigger.alpha=3"], ["trigger.alpha", "(0, 1)"]),
        (["--set", "trigger.alpha='0.05'"], ["trigger.alpha", "not a string"]),
        (["--allowed-host", "evil.example/x"], ["--allowed-host", "not a host name"]),
        (
            ["--set", "simulation.duration=3600", "--set", "simulation.dt=1e-6"],
            ["simulation.duration = 3600", "MAX_LIVE_SAMPLES"],
        ),
        (["--allowed-host", "a" * 300], ["--allowed-host", "not a host name"]),
        (["--classroom", "--max-sessions", "0"], ["--max-sessions", "1-200"]),
        (["--classroom", "--idle-timeout", "soon"], ["--idle-timeout", "1-1440"]),
        (["--classroom", "--instructor-token", "short"], ["--instructor-token", "16-128"]),
        (["--max-sessions", "10"], ["need --classroom"]),
        (["--spill-dir", "records"], ["--spill-dir", "need --classroom"]),
        (["--classroom", "--spill-dir", "/dev/null/records"], ["--spill-dir /dev/null/records: cannot write a file there"]),
        (["--classroom", "--spill-dir", "/dev/shm/petc"], ["--spill-dir /dev/shm/petc", "memory, not disk"]),
        (["--robot", "fr3", "--fci", "127.0.0.1", "--classroom"], ["--robot and --classroom cannot go together"]),
        (["--robot", "fr3"], ["--robot fr3 needs --fci HOST"]),
        (["--fci", "127.0.0.1"], ["need --robot fr3"]),
        (["--no-realtime"], ["need --robot fr3"]),
        (["--watchdog-ms", "20"], ["--watchdog-ms", "need --robot fr3"]),
        (["--robot", "iiwa"], ["--robot", "invalid choice: 'iiwa'"]),
        (["--robot", "fr3", "--fci", "not a host"], ["--fci", "is not an address"]),
        (["--robot", "fr3", "--fci", "127.0.0.1", "--stall-ms", "0"], ["--stall-ms", "outside the allowed range"]),
        (
            ["--robot", "fr3", "--fci", "127.0.0.1", "--preset", "iiwa14_hold"],
            ["--robot fr3 drives an FR3, and preset iiwa14_hold is for plant.model 'iiwa14_authors'", "--preset fr3_paper_h1"],
        ),
    ],
)
def test_serve_refuses_bad_flags_with_exit_2(args, needles, tmp_path):
    r = run_cli("serve", "--presets-dir", str(tmp_path), *args)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    for s in needles:
        assert s in r.stderr, (s, r.stderr)


def test_serve_names_the_flag_of_a_port_in_use(tmp_path):
    import socket

    from ui.app import free_port_block

    base = free_port_block(4)
    with socket.socket() as s:
        s.bind(("127.0.0.1", base + 1))
        s.listen()
        r = run_cli("serve", "--port", str(base), "--presets-dir", str(tmp_path))
    assert r.returncode == 2
    assert f"--api-port: port {base + 1} on 127.0.0.1 is already in use" in r.stderr


def test_shared_formatters_print_missing_and_undefined_alike():
    """The CLI and the studies print through server.schema.units: absent, nan and inf read '-'."""
    from server.schema.units import as_float, fmt, fmt_list, fmt_ms, format_number

    assert [fmt(None), fmt(float("nan")), fmt(float("inf")), fmt(0.06204, ".2f"), fmt(3)] == ["-", "-", "-", "0.06", "3"]
    assert fmt_ms(0.0016) == "1.6" and fmt_ms(None) == "-"
    assert fmt_list([0.0041, None, 2.0]) == "0.0041, -, 2"
    assert math.isnan(as_float(None)) and as_float(2) == 2.0
    assert format_number(float("-inf")) == "-inf" and format_number(0.5) == "0.5"
