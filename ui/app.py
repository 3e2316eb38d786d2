"""``petc serve``: the simulation loop, the viser page, the REST API and rerun in one process.

Ports (all on ``host``, loopback unless the user asks otherwise):

- ``port`` (8080): the viser page the user opens;
- ``api_port`` (port + 1): the FastAPI app, OpenAPI at ``/docs``;
- ``rerun_port`` (port + 2): rerun's gRPC server, and its web viewer on rerun_port + 1.

With ``--robot fr3 --fci HOST`` (:meth:`DashboardServer._robot_session`) the loop drives that arm through
``server.robot`` instead of MuJoCo, its simulated twin pinned as A (``server.live.session.arm``).

Threads: the simulation loop (``server.live.session``, the only writer of the run),
viser's own server thread, the dashboard refresh (``ui.dashboard``), uvicorn,
and the rerun pump (``server.live.telemetry``). :meth:`DashboardServer.stop` stops
them in reverse order and frees the ports; the main thread waits for Ctrl+C or SIGTERM
(:meth:`DashboardServer.serve_forever`), and ignores both once it is stopping.
"""

from __future__ import annotations

import errno
import logging
import random
import signal
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from server.live.api import ApiConfig, create_app
from server.live.heap import trim_heap
from server.live.origins import OriginPolicy
from server.live.session import LiveSession
from server.schema import Preset

if TYPE_CHECKING:  # imported where they start: rerun and viser load only when asked for
    import uvicorn
    import viser
    from fastapi import FastAPI

    from server.live.classroom import Classroom
    from server.live.telemetry import RerunStream, TelemetryPump
    from server.studies.tune import TuneJob
    from ui.classroom import ClassroomPage
    from ui.dashboard import Dashboard

__all__ = ["ServeConfig", "DashboardServer", "PortError", "port_problem", "free_port_block"]

log = logging.getLogger(__name__)

ARM_SWITCH_INTERVAL_S = 0.0001
"""[s] The interpreter's switch interval with a real arm (``--robot``): a thread waiting for the lock gets it
within this (``sys.setswitchinterval``; CPython's default, 5 ms, is five of the arm's cycles). Measured against
the peer with one busy Python thread beside the arm's loop: the command success rate's median 0.41 at 0.5 ms,
0.79 at 0.1 ms (0.92 at 0.02 ms, where the switching halves the loop's own rate)."""

ROBOT_PAGE_RATES = {"scene_hz": 10.0, "plot_hz": 10.0}
"""The page's refresh rates with a real arm (``--robot``; 30 Hz each otherwise): each refresh costs the interpreter lock
the arm's loop needs every cycle, and a browser on the same machine redraws at that rate."""

TRIM_EVERY_S = 5.0
"""[s] How often the classroom's reaper thread gives the heap's free memory back (:func:`server.live.heap.trim_heap`,
a few ms with the GIL released): at its 11-s rounds the soak's RSS swung by 230 MB between two trims."""

_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
"""Ctrl+C, and the signal a container runtime (``docker stop``) or a service manager sends to stop."""


def _stop_once(signum: int, frame: object) -> None:
    """The first stop signal: stop (a ``KeyboardInterrupt`` in the main thread, as Ctrl+C), and ignore any later one.

    A second signal while the server stops raised ``KeyboardInterrupt`` inside :meth:`DashboardServer.stop`
    (a traceback, the stop left half done); one during the interpreter's exit killed it with the signal's
    status. Ignored from here on, the stop goes to its end and the exit status is that of one signal.
    """
    for s in _STOP_SIGNALS:
        signal.signal(s, signal.SIG_IGN)
    raise KeyboardInterrupt


class PortError(RuntimeError):
    """A port the server needs is taken or cannot be bound."""


@dataclass
class ServeConfig:
    """How ``petc serve`` runs.

    Attributes:
        host: Address every part listens on; ``0.0.0.0`` exposes the dashboard to the network.
        port: The viser page.
        api_port: The REST API; None: port + 1.
        rerun_port: rerun's gRPC server (its web viewer on the next port); None: port + 2.
        rerun: Stream to rerun at all.
        ui: Serve the viser page (False: API only, for tests).
        speed: Target real-time factor (inf: as fast as possible).
        loop_runs: A finished run starts again (``--loop``); False: it holds at its end, metrics kept.
        engine: Simulation engine.
        presets_dir: The user presets folder; None: the default of ``server.schema.store``.
        allowed_hosts: Host names the page and the API answer besides IP addresses,
            localhost and ``host`` (``--allowed-host``; see ``server.live.origins``).
        classroom: One private session per browser (``--classroom``, :mod:`ui.classroom`); rerun is off.
        max_sessions: Seats at most in classroom mode (``--max-sessions``).
        idle_timeout_s: [s] A seat without a browser for this long is freed (``--idle-timeout``).
        instructor_token: The instructor's token; None: generated at start (``--instructor-token``).
        tune_dir: Where the Tune tab's studies go (``--tune-dir``); None: ``server.studies.tune.default_root()``.
        spill_dir: Where a classroom's seats spill their records (``--spill-dir``); None:
            ``server.engine.record.default_spill_dir()``.
        robot: Drive this real arm (``--robot``, ``"fr3"``) through ``server.robot`` instead of MuJoCo;
            None: simulate. Not with ``classroom``.
        fci: The arm's FCI address (``--fci``); needed with ``robot``.
        realtime: Ask libfranka for a realtime kernel (``RealtimeConfig.kEnforce``); False: ``--no-realtime``.
        safety: The arm's safety rules (``server.robot.SafetyConfig``: ``--watchdog-ms``, ...); None: the defaults.
    """

    host: str = "127.0.0.1"
    port: int = 8080
    api_port: int | None = None
    rerun_port: int | None = None
    rerun: bool = True
    ui: bool = True
    speed: float = 1.0
    loop_runs: bool = False
    engine: str = "auto"
    presets_dir: Path | None = None
    allowed_hosts: tuple[str, ...] = ()
    classroom: bool = False
    max_sessions: int = 40
    idle_timeout_s: float = 1800.0
    instructor_token: str | None = None
    tune_dir: Path | None = None
    spill_dir: Path | None = None
    robot: str | None = None
    fci: str | None = None
    realtime: bool = True
    safety: Any = None

    @property
    def ports(self) -> dict[str, int]:
        """Flag name -> port, as they will be used."""
        out = {"--port": self.port, "--api-port": self.api_port if self.api_port is not None else self.port + 1}
        if self.rerun and not self.classroom:  # a classroom streams nothing to rerun
            g = self.rerun_port if self.rerun_port is not None else self.port + 2
            out["--rerun-port"] = g
            out["--rerun-port (+1, web viewer)"] = g + 1
        return out


def port_problem(host: str, port: int) -> str | None:
    """Why ``port`` cannot be bound on ``host`` (None if it can)."""
    if not 1 <= port <= 65535:
        return f"port {port} is outside 1-65535"
    fam = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(fam, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                return f"port {port} on {host} is already in use"
            return f"cannot listen on {host}:{port}: {e.strerror or e}"
    return None


def _ephemeral_low() -> int:
    """The first port of the kernel's range for outgoing connections (32768 when it cannot be read)."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_port_block(count: int = 4, host: str = "127.0.0.1") -> int:
    """A port p such that p, p + 1, ..., p + count - 1 are free on ``host`` now (for tests and benchmarks).

    The block lies below the range the kernel hands to outgoing connections: a port from
    that range can be taken by any connection (the dashboard's own rerun client among
    them) between this check and the bind, as a CI run once saw.
    """
    top = max(2000, _ephemeral_low()) - count
    rng = random.Random()
    for _ in range(500):
        p = rng.randrange(1024 if top < 20000 else 20000, top)
        if all(port_problem(host, q) is None for q in range(p, p + count)):
            return p
    raise PortError(f"no {count} consecutive free ports on {host}")


def _url_host(host: str) -> str:
    if host in ("0.0.0.0", "::", ""):
        return "127.0.0.1"
    return f"[{host}]" if ":" in host else host


@dataclass
class DashboardServer:
    """Every part of the dashboard, started and stopped together.

    Args:
        preset: The settings to start with.
        config: Addresses and options.
    """

    preset: Preset
    config: ServeConfig = field(default_factory=ServeConfig)

    def __post_init__(self) -> None:
        self.session: LiveSession | None = None
        self.urls: dict[str, str] = {}
        self._viser: viser.ViserServer | None = None
        self._ui: Dashboard | None = None
        self._uvicorn: uvicorn.Server | None = None
        self._uvicorn_thread: threading.Thread | None = None
        self._rerun: RerunStream | None = None
        self._pump: TelemetryPump | None = None
        self.tune: TuneJob | None = None
        self.app: FastAPI | None = None
        self.classroom: Classroom | None = None
        self._page: ClassroomPage | None = None
        self._reaper_stop = threading.Event()
        self._plant: Any = None  # --robot: the connected arm (server.robot.FrankaPlant), closed last

    def start(self) -> dict[str, str]:
        """Start everything; returns name -> URL. Raises :class:`PortError` if a port is taken."""
        c = self.config
        rerun_ports = [p for flag, p in c.ports.items() if flag.startswith("--rerun-port")]
        if any(port_problem(c.host, p) for p in rerun_ports):
            from server.live.telemetry import reclaim_ports

            reclaim_ports(c.host, rerun_ports)  # a viewer server left by a dashboard that was killed
        for flag, port in c.ports.items():
            why = port_problem(c.host, port)
            if why:
                raise PortError(f"{flag}: {why}; choose another with {flag.split(' ')[0]} P")
        h = _url_host(c.host)
        ports = c.ports
        if c.classroom:
            return self._start_classroom(h, ports)
        if c.robot:
            self.session = self._robot_session()
        else:
            self.session = LiveSession(self.preset, engine=c.engine, speed=c.speed, loop_runs=c.loop_runs)
        from server.schema.store import UserPresets

        store = UserPresets(c.presets_dir)
        store.remove_leftovers()  # of saves cut short by a kill
        api_port = ports["--api-port"]
        self.urls = {
            "dashboard": f"http://{h}:{c.port}/",
            "api": f"http://{h}:{api_port}/api",
            "docs": f"http://{h}:{api_port}/docs",
        }
        rrd = None
        if c.rerun:
            from server.live.telemetry import RerunStream, TelemetryPump, session_rrd

            self._rerun = RerunStream(host=c.host, grpc_port=ports["--rerun-port"], web_port=ports["--rerun-port"] + 1)
            self.urls["rerun_viewer"] = self._rerun.viewer_url
            self.urls["rerun_grpc"] = self._rerun.grpc_url
            rrd = session_rrd
            self._pump = TelemetryPump(self._rerun, self.session.snapshot)
        from server.studies.bounds import LiveTheory

        theory = LiveTheory(self.session)
        policy = OriginPolicy.for_server(c.host, ports.values(), c.allowed_hosts)
        from server.studies.tune import TuneJob

        self.tune = TuneJob(c.tune_dir)
        self.app = create_app(
            self.session, ApiConfig(urls=self.urls, store=store, rrd=rrd, theory=theory, policy=policy, tune=self.tune)
        )
        self.session.start()
        if self._pump is not None:
            self._pump.start()
        if c.ui:
            from ui._viser_guard import guarded_viser_server
            from ui.dashboard import Dashboard

            self._viser = guarded_viser_server(c.host, c.port, policy, verbose=False)
            if self._viser.get_port() != c.port:  # viser moves on silently when a port is busy
                got = self._viser.get_port()
                self.stop()
                raise PortError(f"--port: port {c.port} was taken (viser moved to {got}); choose another with --port P")
            self._ui = Dashboard(
                self._viser,
                self.session,
                rerun_url=self.urls.get("rerun_viewer"),
                api_url=f"http://{h}:{api_port}",
                rrd_bytes=(lambda: rrd(self.session)) if rrd is not None else None,
                store=store,
                theory=theory,
                tune=self.tune,
                **(ROBOT_PAGE_RATES if c.robot else {}),
            )
            self._ui.start()
        self._start_uvicorn(c.host, api_port)
        return self.urls

    def _robot_session(self) -> LiveSession:
        """``--robot``: connect the arm (``server.robot``, RobotStop within seconds when nothing answers) and a
        session that drives it, paused: nothing moves before the user presses Start (``server.live.session.arm``)."""
        import sys

        from server.live.session import ArmMode
        from server.robot import FrankaPlant, SafetyConfig, robot_preset
        from server.robot.run import attach_sent
        from server.studies.bounds import prepare_theory

        c = self.config
        if c.classroom or not c.fci:
            raise ValueError("--robot needs --fci and cannot go with --classroom")
        plant = FrankaPlant.connect(c.fci, robot_preset(self.preset), realtime=c.realtime, safety=c.safety or SafetyConfig())
        self._plant = plant
        # The arm's cycles wait for the interpreter lock whenever another thread (the page's refresh, the API)
        # holds it: a short switch interval hands it back within a cycle (CPython's default is 5 ms).
        sys.setswitchinterval(ARM_SWITCH_INTERVAL_S)
        mode = ArmMode(
            plant,
            name=f"{c.robot.upper()} at {c.fci}",
            run_preset=robot_preset,
            attach=lambda rec: attach_sent(rec, plant),
            prepare=prepare_theory,  # the Concepts tab's model constants, before the arm moves
        )
        try:
            return LiveSession(self.preset, arm=mode, paused=True, loop_runs=False)
        except Exception:
            plant.close()
            raise

    def _start_classroom(self, h: str, ports: dict[str, int]) -> dict[str, str]:
        """``--classroom``: the seats, their REST routes and the per-browser page (rerun: each seat's ``.rrd`` download, no stream)."""
        from server.engine.record import Spill, default_spill_dir
        from server.live.classroom import SEAT_TICK_S, Classroom
        from server.live.session.pace import SharedBudget, calibrate
        from server.schema.store import UserPresets
        from ui._viser_guard import guarded_viser_server
        from ui.classroom import ClassroomPage

        c = self.config
        spill = Spill(c.spill_dir or default_spill_dir())  # SpillError naming --spill-dir

        def seat_session(preset: Preset) -> LiveSession:
            s = LiveSession(
                preset, engine=c.engine, speed=c.speed, loop_runs=c.loop_runs, paused=True, tick_s=SEAT_TICK_S, spill=spill
            )
            s.start()
            return s

        self.classroom = Classroom(
            self.preset,
            max_sessions=c.max_sessions,
            idle_timeout_s=c.idle_timeout_s,
            instructor_token=c.instructor_token,
            session_factory=seat_session,
            budget=SharedBudget(cost=calibrate(self.preset, engine=c.engine)),  # a short timed burst, about 1 s
            spill=spill,
        )
        store = UserPresets(c.presets_dir)
        store.remove_leftovers()
        api_port = ports["--api-port"]
        self.urls = {
            "dashboard": f"http://{h}:{c.port}/",
            "instructor": f"http://{h}:{c.port}/?instructor={self.classroom.instructor_token}",
            "api": f"http://{h}:{api_port}/api",
            "docs": f"http://{h}:{api_port}/docs",
        }
        policy = OriginPolicy.for_server(c.host, [c.port, api_port], c.allowed_hosts)
        rrd = None
        if c.rerun:  # each seat's run as a .rrd download; nothing streamed (docs/classroom.md)
            from server.live.telemetry import session_rrd as rrd
        self.app = create_app(None, ApiConfig(urls=self.urls, store=store, policy=policy, classroom=self.classroom, rrd=rrd))
        if c.ui:
            self._viser = guarded_viser_server(c.host, c.port, policy, verbose=False)
            if self._viser.get_port() != c.port:
                got = self._viser.get_port()
                self.stop()
                raise PortError(f"--port: port {c.port} was taken (viser moved to {got}); choose another with --port P")
            self._page = ClassroomPage(self._viser, self.classroom, api_url=f"http://{h}:{api_port}", store=store, rrd=rrd)
        self._start_uvicorn(c.host, api_port)
        reap_every = min(30.0, c.idle_timeout_s / 4)

        def reap() -> None:
            last = time.monotonic()
            while not self._reaper_stop.wait(min(reap_every, TRIM_EVERY_S)):
                if time.monotonic() - last >= reap_every - 0.01:
                    last = time.monotonic()
                    self.reap_once()
                else:
                    trim_heap()

        threading.Thread(target=reap, name="petc-classroom-reaper", daemon=True).start()
        return self.urls

    def reap_once(self) -> list[str]:
        """One round of the classroom's reaper: free the seats idle too long, then give the heap's free memory back
        (:func:`server.live.heap.trim_heap`: what the day's pages and runs freed); returns the codes freed.

        Between two rounds the reaper's thread trims every :data:`TRIM_EVERY_S` as well."""
        freed = self.classroom.reap() if self.classroom is not None else []
        trim_heap()
        return freed

    def _start_uvicorn(self, host: str, port: int) -> None:
        import uvicorn

        cfg = uvicorn.Config(self.app, host=host, port=port, log_level="warning", lifespan="off")
        self._uvicorn = uvicorn.Server(cfg)
        self._uvicorn_thread = threading.Thread(target=self._uvicorn.run, name="petc-api", daemon=True)
        self._uvicorn_thread.start()
        deadline = time.monotonic() + 10.0
        while not self._uvicorn.started:
            if not self._uvicorn_thread.is_alive() or time.monotonic() > deadline:
                self.stop()
                raise PortError(f"--api-port: the REST API could not start on {host}:{port}")
            time.sleep(0.02)

    def stop(self) -> None:
        """Stop everything (idempotent) and free the ports; a real arm's motion ends first."""
        if self.session is not None and self.session.real_arm:
            self.session.stop_motion("the dashboard stopped")
        if self._uvicorn is not None:
            self._uvicorn.should_exit = True
            if self._uvicorn_thread is not None:
                self._uvicorn_thread.join(5.0)
            self._uvicorn = None
        if self._ui is not None:
            self._ui.stop()
            self._ui = None
        if self.tune is not None:
            self.tune.stop(terminate_after_s=15.0)  # its finished trials stay in its folder
        self._reaper_stop.set()
        if self._page is not None:
            self._page.stop()
            self._page = None
        if self.classroom is not None:
            self.classroom.close()
        if self._viser is not None:
            self._viser.stop()
            self._viser = None
        if self._pump is not None:
            self._pump.stop()
            self._pump = None
        if self.session is not None:
            self.session.stop()
        if self._rerun is not None:
            self._rerun.close()
            self._rerun = None
        if self._plant is not None:  # after the session: its loop finished the motion
            self._plant.close()
            self._plant = None

    def serve_forever(self) -> None:
        """Block until Ctrl+C or SIGTERM, then stop.

        In the main thread (``petc serve``), the first of those signals stops the server and any later one is
        ignored until the process has exited (:func:`_stop_once`); the handlers stay so, for the process is on
        its way out. Elsewhere, until a ``KeyboardInterrupt``.
        """
        try:
            if threading.current_thread() is threading.main_thread():
                for s in _STOP_SIGNALS:
                    signal.signal(s, _stop_once)
            while True:
                time.sleep(0.5)
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()

    def __enter__(self) -> DashboardServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
