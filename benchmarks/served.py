"""A real ``petc serve`` in a subprocess, for the benchmarks that drive it from outside (soak, fuzz).

server = ServeProcess(free_port_block(4), workdir, "--speed", "max")
server.start()            # waits for GET /api/health (the first start compiles the kernel)
...                       # server.api_url, server.rss_mb(), server.tail()
server.stop()             # SIGTERM (petc serve stops as on Ctrl+C), SIGKILL after 20 s
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
START_TIMEOUT_S = 120.0
STOP_TIMEOUT_S = 20.0


def proc_status(pid: int | None) -> tuple[float, int] | None:
    """(VmRSS [MB], threads) of a process from /proc/PID/status; None if it is gone (or a zombie)."""
    if pid is None:
        return None
    try:
        fields = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines() if ":" in line)
        return int(fields["VmRSS"].split()[0]) / 1024, int(fields["Threads"])
    except (OSError, KeyError, ValueError):
        return None


class ServeProcess:
    """One ``python -m server.cli serve`` on ``port`` (API on port + 1), user presets and log in ``workdir``.

    It runs in a session of its own, so a Ctrl+C in the benchmark's terminal
    reaches the benchmark only, which then stops the server itself.
    """

    def __init__(self, port: int, workdir: Path, *args: str) -> None:
        self.port = port
        self.api_url = f"http://127.0.0.1:{port + 1}"
        self.log = workdir / "serve.log"
        self.presets = workdir / "presets"
        self.presets.mkdir(parents=True, exist_ok=True)
        self.cmd = [sys.executable, "-m", "server.cli", "serve", "--port", str(port), "--presets-dir", str(self.presets), *args]
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        """Start it and wait until ``GET /api/health`` answers; raises RuntimeError (with the log's tail) if it does not."""
        print("server: " + " ".join(self.cmd), flush=True)
        with open(self.log, "wb") as out:
            self.proc = subprocess.Popen(
                self.cmd,
                cwd=ROOT,
                stdout=out,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
                start_new_session=True,
            )
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < START_TIMEOUT_S:
            if self.proc.poll() is not None:
                raise RuntimeError(f"petc serve exited with {self.proc.returncode} while starting\n{self.tail()}")
            try:
                if httpx.get(f"{self.api_url}/api/health", timeout=2.0).status_code == 200:
                    print(
                        f"server: healthy after {time.perf_counter() - t0:.1f} s (pid {self.proc.pid}, page :{self.port}, "
                        f"API :{self.port + 1}, log {self.log})",
                        flush=True,
                    )
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.5)
        raise RuntimeError(f"petc serve not healthy after {START_TIMEOUT_S:.0f} s\n{self.tail()}")

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def rss_mb(self) -> float:
        """VmRSS of the server process [MB] (nan if gone)."""
        st = proc_status(self.proc.pid if self.proc is not None else None)
        return st[0] if st else float("nan")

    def tail(self, lines: int = 40) -> str:
        try:
            text = self.log.read_text(errors="replace").splitlines()[-lines:]
        except OSError:
            return "(no server log)"
        return "---- server log (tail) ----\n" + "\n".join(text) + "\n---- end of server log ----"

    def stop(self) -> str:
        """SIGTERM, then SIGKILL after STOP_TIMEOUT_S; returns (and prints) how it ended.

        SIGTERM, not SIGINT: petc serve stops the same way on either, but a
        shell starts a background job with SIGINT ignored, and the server
        inherits that.
        """
        if self.proc is None:
            return "never started"
        if self.proc.poll() is not None:
            return f"had already exited (status {self.proc.returncode})"
        self.proc.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        try:
            self.proc.wait(STOP_TIMEOUT_S)
            ending = f"stopped on SIGTERM in {time.monotonic() - t0:.1f} s (status {self.proc.returncode})"
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            ending = f"did not stop within {STOP_TIMEOUT_S:.0f} s of SIGTERM: killed"
        print(f"server: {ending}", flush=True)
        return ending
