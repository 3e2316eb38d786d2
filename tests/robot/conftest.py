"""The libfranka protocol peer the robot tests drive: franka-sim, in a virtual environment of its own.

franka-sim pins numpy 1.26 and mujoco < 3.3, so it cannot live in the
project's environment; ``.ci/run`` makes ``.franka-venv`` at the repository's
top (``pip install franka-sim``). :func:`franka_peer` starts it once for the
tests of this folder (and stops it after them: the tests that follow get the
machine back), headless on 127.0.0.1:1337, with the FCI's communication and
motion limits enforced, with the project's own FR3 model (``FR3_MJCF``), so
it downloads nothing, and at a realtime priority where the system allows it
(:func:`_as_the_robot`). Where to find it: ``PETC_FRANKA_SIM`` (the path of
``run-franka-sim-server``), else ``.franka-venv/bin/``. Without a peer the
tests skip, unless ``PETC_REQUIRE_PEER=1`` (CI), where they fail.

libfranka always connects to port 1337, so one peer serves these tests, and the tests that use it run one after another (under pytest-xdist,
in one group: ``tests/conftest.py``).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FR3_MJCF = ROOT / "server" / "engine" / "models" / "fr3.xml"
PEER_FLAGS = ("--no-gripper", "--enforce-comm-constraints", "--enforce-motion-limits")
PEER_PRIORITY = 50
"""The peer's SCHED_FIFO priority: above every ordinary process (a browser test's Chromium, a dashboard's page
threads), below libfranka's own control thread (it takes the highest, 99, where allowed, as on a real arm's PC)."""


def _as_the_robot() -> None:
    """Run the peer (in its process, before it starts) as the robot it stands for: a controller of its own, not a
    process that shares two cores with a browser. SCHED_FIFO where allowed (root, CAP_SYS_NICE), else nice -10, else
    as it is. It sleeps between its 1 ms cycles, so a realtime priority does not take a core from the rest."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(PEER_PRIORITY))
    except (OSError, AttributeError):
        try:
            os.nice(-10)
        except OSError:
            pass


def _peer_executable() -> Path | None:
    env = os.environ.get("PETC_FRANKA_SIM")
    if env:
        return Path(env)
    local = ROOT / ".franka-venv" / "bin" / "run-franka-sim-server"
    if local.exists():
        return local
    found = shutil.which("run-franka-sim-server")
    return Path(found) if found else None


def _answers(port: int = 1337) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
        return True
    except OSError:
        return False


def _missing(why: str):
    if os.environ.get("PETC_REQUIRE_PEER") == "1":
        pytest.fail(f"the libfranka peer is required (PETC_REQUIRE_PEER=1) but {why}")
    pytest.skip(f"no libfranka peer: {why} (.ci/run installs franka-sim in .franka-venv)")


class Peer:
    """The running peer: its process and log, and a way back to a clean idle state between tests."""

    def __init__(self, proc: subprocess.Popen, log: Path) -> None:
        self.proc = proc
        self.log = log
        self.host = "127.0.0.1"

    def robot(self):
        """A libfranka connection of the test's own, the test's thread left at its scheduling policy (libfranka's
        ``Robot(...)`` raises it to SCHED_FIFO, and the threads it starts would inherit that)."""
        import pylibfranka as pf

        before = os.sched_getscheduler(0), os.sched_getparam(0)
        try:
            return pf.Robot(self.host, pf.RealtimeConfig.kIgnore)
        finally:
            os.sched_setscheduler(0, *before)

    def idle(self) -> None:
        """Clear an error a test left (the tests' business; the product never recovers by itself)."""
        import pylibfranka as pf

        r = self.robot()
        if r.read_once().robot_mode == pf.RobotMode.Reflex:
            r.automatic_error_recovery()
        del r

    def log_text(self) -> str:
        return self.log.read_text(errors="replace")


@pytest.fixture(scope="package")
def franka_peer(tmp_path_factory) -> Peer:
    """franka-sim on 127.0.0.1:1337 for the tests of this folder (skips, or fails under PETC_REQUIRE_PEER=1, without
    one)."""
    if os.environ.get("PETC_REQUIRE_PEER") != "1":
        pytest.importorskip("pylibfranka")
    exe = _peer_executable()
    if exe is None or not exe.exists():
        _missing(f"run-franka-sim-server is not found ({exe or 'PETC_FRANKA_SIM unset, no .franka-venv'})")
    if _answers():
        pytest.fail("something already listens on TCP 1337 (a stale franka-sim?): stop it, the tests start their own")
    log = tmp_path_factory.mktemp("peer") / "franka-sim.log"
    env = dict(os.environ, FR3_MJCF=str(FR3_MJCF))
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            [str(exe), *PEER_FLAGS],
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
            preexec_fn=_as_the_robot,
        )
    check = exe.parent / "franka-sim-check"
    try:
        subprocess.run([str(check), "--host", "127.0.0.1", "--port", "1337", "--timeout", "60"], check=True, capture_output=True)
    except (subprocess.CalledProcessError, FileNotFoundError) as e:
        proc.terminate()
        pytest.fail(f"franka-sim did not come up ({e}); its log:\n{log.read_text(errors='replace')[-3000:]}")
    yield Peer(proc, log)
    proc.send_signal(signal.SIGTERM)  # it ignores SIGINT
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)
    deadline = time.monotonic() + 5
    while _answers() and time.monotonic() < deadline:
        time.sleep(0.1)


@pytest.fixture
def peer(franka_peer: Peer) -> Peer:
    """The session's peer, idle (no error latched) at the start of the test."""
    franka_peer.idle()
    return franka_peer
