"""Runs rerun's viewer server as a child that cannot outlive the dashboard.

``python -I -S _rerun_watchdog.py RERUN_EXE ARGS...``, started by
:func:`server.live.telemetry.viewer.start_viewer` for
:class:`server.live.telemetry.RerunStream`. It imports nothing of the
project (the interpreter runs it without site-packages), so it starts in a
few milliseconds. It starts ``RERUN_EXE ARGS...`` and:

- ends it when the dashboard process (this script's parent) is gone, however
  it died (SIGKILL included): it polls its parent every 0.1 s;
- has the kernel kill it with SIGKILL should this watchdog itself die
  (``PR_SET_PDEATHSIG`` on Linux: set in the child before it runs rerun,
  which is safe here because this process has one thread);
- passes a SIGTERM on (a normal stop) and ignores SIGINT, which a terminal's
  Ctrl+C sends to rerun itself as well;
- exits with rerun's exit status, so the dashboard sees a failed start.
"""

import os
import signal
import subprocess
import sys
import time

try:
    import ctypes

    _libc = ctypes.CDLL(None, use_errno=True)
except (ImportError, OSError):  # pragma: no cover - not Linux/glibc-like: the polling alone
    _libc = None

_PR_SET_PDEATHSIG = 1
_POLL_S = 0.1


def _die_with_watchdog() -> None:
    """In the child, between fork and exec: SIGKILL it when this watchdog dies."""
    if _libc is not None and sys.platform.startswith("linux"):
        _libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)


def main() -> int:
    # The dashboard's pid as it passed it (PETC_RERUN_PARENT = "pid:start"), not
    # getppid(): had it died already, getppid() would name the new parent.
    parent = os.environ.get("PETC_RERUN_PARENT", "").partition(":")[0]
    dashboard = int(parent) if parent.isdigit() else os.getppid()
    if len(sys.argv) < 2:
        print("usage: _rerun_watchdog.py RERUN_EXE [ARGS...]", file=sys.stderr)
        return 2
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    child = subprocess.Popen(sys.argv[1:], preexec_fn=_die_with_watchdog)
    signal.signal(signal.SIGTERM, lambda *_: child.terminate())
    while child.poll() is None:
        if os.getppid() != dashboard:  # orphaned: the dashboard died without stopping us
            child.kill()
            break
        time.sleep(_POLL_S)
    return child.wait()


if __name__ == "__main__":
    sys.exit(main())
