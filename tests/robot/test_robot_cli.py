"""``petc robot``'s input checks: each refused with exit 2 and a message naming the flag or field and what is allowed.

None of these reaches a robot: the checks run before anything connects (no peer needed).
"""

from __future__ import annotations

import subprocess
import sys

import pytest


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "server.cli", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(
    "args, needles",
    [
        (["--preset", "iiwa14_paper"], ["plant.model = 'iiwa14_authors'", "allowed: fr3"]),
        (["--preset", "fr3_paper_h1", "--set", "trigger.alpha=2"], ["trigger.alpha", "(0, 1)"]),
        (["--preset", "fr3_paper_h1", "--approach-speed", "3"], ["--approach-speed", "0.01-0.5 rad/s"]),
        (["--preset", "fr3_paper_h1", "--approach-max", "x"], ["--approach-max", "allowed: 0-2"]),
        (["--preset", "fr3_paper_h1", "--watchdog-ms", "0"], ["--watchdog-ms", "0.5-1000 ms"]),
        (["--preset", "fr3_paper_h1", "--stall-ms", "9000"], ["--stall-ms", "2-5000 ms"]),
        (["--preset", "fr3_paper_h1", "--duration", "-1"], ["--duration", "(0, 3600]"]),
    ],
)
def test_bad_input_is_refused_before_anything_connects(args, needles):
    r = run_cli("robot", "--fci", "192.0.2.1", *args)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and "connecting" not in r.stderr
    for s in needles:
        assert s in r.stderr, (s, r.stderr)


def test_fci_is_required():
    r = run_cli("robot", "--preset", "fr3_paper_h1")
    assert r.returncode == 2 and "--fci" in r.stderr
