"""The rerun viewer server as a child process: found, started, stopped, and its stale copies ended.

rerun's own command-line viewer (``rerun --serve-web``, shipped in the
rerun-sdk wheel as package ``rerun_cli``) hosts the gRPC server and the web
viewer. It runs under ``server/live/_rerun_watchdog.py`` (:data:`_WATCHDOG`),
which ends it with the dashboard, even on SIGKILL, with a private rerun
configuration in which usage analytics are disabled
(:func:`_private_rerun_env`), and with :data:`_PARENT_ENV` naming the
dashboard that started it, so that a viewer left behind by a dashboard that
is gone can be told from one of a live dashboard (:func:`stale_viewers`)
and ended (:func:`reclaim_ports`). Linux only for the last two (/proc).
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence

log = logging.getLogger(__package__)  # the package's one logger, "server.live.telemetry"

SERVER_MEMORY_LIMIT = "512MB"
"""What the gRPC server buffers for late viewers; beyond it the oldest data is dropped."""

_SERVER_START_TIMEOUT_S = 30.0
"""[s] How long the viewer server may take to listen on both ports."""


def _rerun_cli() -> str:
    """The ``rerun`` executable shipped in the rerun-sdk wheel (package ``rerun_cli``)."""
    import importlib.util

    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        exe = os.path.join(os.path.dirname(spec.origin), "rerun.exe" if sys.platform.startswith("win") else "rerun")
        if os.path.exists(exe):
            return exe
    found = shutil.which("rerun")
    if found:
        return found
    raise RuntimeError("the rerun viewer (package rerun_cli of rerun-sdk) is not installed")


def _private_rerun_env(exe: str) -> dict[str, str]:
    """Environment for the child viewer: its own rerun config, analytics disabled."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    root = os.path.join(base, "petc-dashboard", "rerun")
    env = dict(os.environ, XDG_CONFIG_HOME=os.path.join(root, "config"), XDG_DATA_HOME=os.path.join(root, "data"))
    if not os.path.exists(os.path.join(env["XDG_CONFIG_HOME"], "rerun", "analytics.json")):
        os.makedirs(env["XDG_CONFIG_HOME"], exist_ok=True)
        subprocess.run(
            [exe, "analytics", "disable"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=30, check=False
        )
    return env


_WATCHDOG = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "_rerun_watchdog.py")
"""``server/live/_rerun_watchdog.py``: runs the viewer server so that it ends with this process, even on SIGKILL (see that file)."""

_PARENT_ENV = "PETC_RERUN_PARENT"
"""Set in the viewer server's environment: ``"<pid>:<start time>"`` of the dashboard that started it."""


def _process_key(pid: int) -> str:
    """``"pid:start"`` with the process's start time (clock ticks after boot), so a reused pid does not match."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
        return f"{pid}:{int(fields[19])}"
    except (OSError, IndexError, ValueError):
        return f"{pid}:?"


def stale_viewers(ports: Sequence[int]) -> list[int]:
    """PIDs of rerun viewer servers on any of ``ports`` left behind by a dashboard that is gone.

    A viewer server of ours carries :data:`_PARENT_ENV` in its environment;
    it is stale when the process named there no longer exists (or its pid now
    belongs to another process). A viewer of a dashboard that still runs, or
    any process that is not ours, is never listed. Linux only (/proc); [] elsewhere.
    """
    if not os.path.isdir("/proc"):
        return []
    wanted = {str(int(p)) for p in ports}
    out = []
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            with open(f"/proc/{entry.name}/cmdline", "rb") as f:
                argv = f.read().decode("utf-8", "replace").split("\0")
            if "--serve-web" not in argv:
                continue
            held = {argv[i + 1] for i, a in enumerate(argv[:-1]) if a in ("--port", "--web-viewer-port")}
            if not held & wanted:
                continue
            with open(f"/proc/{entry.name}/environ", "rb") as f:
                env = dict(kv.split("=", 1) for kv in f.read().decode("utf-8", "replace").split("\0") if "=" in kv)
        except OSError:  # gone meanwhile, or not ours to read
            continue
        key = env.get(_PARENT_ENV)
        if key is None:
            continue
        parent = key.partition(":")[0]
        if parent.isdigit() and _process_key(int(parent)) != key:
            out.append(int(entry.name))
    return sorted(out)


def reclaim_ports(host: str, ports: Sequence[int], timeout_s: float = 5.0) -> list[int]:
    """End the stale viewer servers (:func:`stale_viewers`) holding ``ports``; wait until the ports are free.

    Returns:
        The PIDs ended ([] if none was found).
    """
    pids = stale_viewers(ports)
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        log.warning(
            "telemetry: ended the rerun viewer server (pid %d) left on port %s by a dashboard that is gone",
            pid,
            "/".join(map(str, ports)),
        )
    deadline = time.monotonic() + timeout_s
    probe = browser_host(host)
    while pids and any(_listening(probe, p) for p in ports) and time.monotonic() < deadline:
        time.sleep(0.05)
    return pids


def _listening(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


def browser_host(host: str) -> str:
    """Where a browser on this machine reaches a server bound to ``host``: 127.0.0.1 for a wildcard address."""
    return "127.0.0.1" if host in ("0.0.0.0", "::", "") else host


def start_viewer(host: str, grpc_port: int, web_port: int) -> subprocess.Popen[bytes]:
    """Start the viewer server (under the watchdog) and wait until both its ports listen.

    Args:
        host: IP the gRPC server and the web viewer bind.
        grpc_port: Port of the gRPC server.
        web_port: Port of the web viewer (HTTP).

    Returns:
        The child process (the watchdog); :func:`stop_viewer` ends it.

    Raises:
        RuntimeError: it could not start, exited, or did not listen within
            :data:`_SERVER_START_TIMEOUT_S` (the message ends with its stderr).
    """
    exe = _rerun_cli()
    env = _private_rerun_env(exe)
    env[_PARENT_ENV] = _process_key(os.getpid())
    cmd = [
        sys.executable,
        "-I",
        "-S",
        _WATCHDOG,
        exe,
        "--serve-web",
        "--bind",
        host,
        "--port",
        str(grpc_port),
        "--web-viewer-port",
        str(web_port),
        "--server-memory-limit",
        SERVER_MEMORY_LIMIT,
        "--hide-welcome-screen",
    ]
    try:
        proc = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    except OSError as exc:
        raise RuntimeError(f"rerun viewer server did not start ({exe}): {exc}") from exc
    deadline = time.monotonic() + _SERVER_START_TIMEOUT_S
    probe = browser_host(host)
    while not (_listening(probe, grpc_port) and _listening(probe, web_port)):
        if proc.poll() is not None or time.monotonic() > deadline:
            err = stop_viewer(proc)
            raise RuntimeError(
                f"rerun viewer server on {host}:{grpc_port} (gRPC) and :{web_port} (web) "
                f"did not start: {err.strip()[-500:] or 'timed out'}"
            )
        time.sleep(0.05)
    return proc


def stop_viewer(proc: subprocess.Popen[bytes]) -> str:
    """End a viewer server from :func:`start_viewer` (SIGTERM, then SIGKILL after 5 s); returns what it wrote on stderr."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)
    try:
        return (proc.stderr.read() or b"").decode("utf-8", "replace") if proc.stderr else ""
    except (OSError, ValueError):
        return ""
