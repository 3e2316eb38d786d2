"""Fixtures shared by the tests: presets, a live session factory, ``wait_for``, ``read_rrd``, ``LoggedPlant``.

The tests stand in folders that mirror the packages (``controller/``,
``schema/``, ``engine/``, ``studies/``, ``live/``, ``ui/``); the CLI's tests
are at the top.

The suite runs in two processes (pytest-xdist's ``-n 2 --dist loadgroup`` in
pyproject's addopts; ``pytest -n 0`` runs it in one). :func:`pytest_collection_modifyitems`
puts every test in an xdist group, and one worker runs a group's tests one after the
other, in their order:

- the browser tests (``tests/ui/test_browser*.py``) are the group :data:`BROWSER`, handed
  out first (the longest group): one Chromium at a time. Two browser modules at once, each
  page drawing software WebGL, starved each other on a loaded 2-core machine: charts 45 s
  behind the run, waits of 120 s timed out, in two runs of six;
- any other module is a group of its own (its module-scoped fixtures, a served dashboard
  or a simulated run, are built once, and its tests run in their order), the longest
  (:data:`_LONGEST`) first: one started last would keep one worker busy alone at the end;
- everything under ``tests/robot/`` is the group :data:`FRANKA_PEER` without saying so:
  those tests all talk to the one ``franka-sim`` on TCP port 1337.

A test that needs a resource of the machine that only one test may hold at a time
declares it with ``pytestmark = pytest.mark.xdist_group("<resource>")`` (or the mark
on the test): every test of that name runs in one worker, in turn.
"""

from __future__ import annotations

import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server.engine.plant import MujocoPlant, PlantConfig
from server.engine.simulation import plant_config
from server.live.telemetry import TIMELINE
from server.schema import Preset, load_preset

FRANKA_PEER = "franka_peer"
"""The xdist group of the tests that drive the protocol peer on TCP 1337 (all of ``tests/robot/``)."""
BROWSER = "browser"
"""The xdist group of the browser tests (``tests/ui/test_browser*.py``): one Chromium at a time, handed out first."""
_LONGEST = ("ui/test_serve.py", "studies/test_reproduce.py", "studies/test_tune.py", "live/test_api_tune.py")
"""The longest other modules (relative to ``tests/``), longest first (a 2-core run under load): handed out right
after the browser group. Only the order: a module missing here runs all the same, later."""

_TESTS = Path(__file__).resolve().parent


def _module_of(item: pytest.Item) -> str:
    """``item``'s file relative to ``tests/`` (``ui/test_browser.py``), or its full path outside ``tests/``."""
    path = item.path.resolve()
    return path.relative_to(_TESTS).as_posix() if path.is_relative_to(_TESTS) else path.as_posix()


def pytest_configure(config: pytest.Config) -> None:
    """Register ``xdist_group`` (pytest-xdist does too; without it, as with ``-p no:xdist``, the mark only groups nothing)."""
    config.addinivalue_line("markers", "xdist_group(name): run every test of this name in one xdist worker, in turn")


def _group_of(module: str) -> str:
    """The xdist group of the tests in ``module`` (relative to ``tests/``) that name none."""
    if module.startswith("robot/"):
        return FRANKA_PEER
    return BROWSER if module.startswith("ui/test_browser") else module


@pytest.hookimpl(tryfirst=True)  # before ``-m`` selects: the robot mark must be on the items by then
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark every test under ``tests/robot/`` ``alone`` (pyproject's addopts leave those out, ``-m 'not alone'``: they
    run by themselves after the rest, ``pytest -m alone -n 0``: a 1 kHz loop against the peer beside a browser test
    on two cores loses its cycles; a timing test may carry the mark too). Give every test an xdist group (its own ``xdist_group`` mark, else :func:`_group_of` its module; see the
    module's docstring), and put the browser group first, then the longest modules (:data:`_LONGEST`).

    The order is stable otherwise: a worker takes the groups in this order (pyproject sets
    ``--no-loadscope-reorder``, which would otherwise hand out the groups with the most tests first)."""
    # The peer's group first (it runs only in the "alone" phase): its page test starts a niced Chromium of its own,
    # which must be closed before the browser group's session Chromium starts (one sync Playwright at a time).
    rank = {FRANKA_PEER: -1, BROWSER: 0} | {m: k + 1 for k, m in enumerate(_LONGEST)}
    order: dict[int, int] = {}
    for item in items:
        if _module_of(item).startswith("robot/"):
            item.add_marker(pytest.mark.alone)
        mark = item.get_closest_marker("xdist_group")
        group = _group_of(_module_of(item)) if mark is None else str((mark.args or [mark.kwargs.get("name")])[0])
        if mark is None:
            item.add_marker(pytest.mark.xdist_group(group))
        order[id(item)] = rank.get(group, len(rank))
    items.sort(key=lambda item: order[id(item)])


def _wait_for(pred: Callable[[], Any], timeout: float = 20.0, what: str = "condition", poll_s: float = 0.005) -> Any:
    """Poll ``pred()`` until it returns something true, and return that; fail after ``timeout`` [s]."""
    t0 = time.monotonic()
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(poll_s)


@pytest.fixture
def wait_for() -> Callable[..., Any]:
    """``wait_for(pred, timeout=20, what=...)``: poll until ``pred()`` is true and return its value."""
    return _wait_for


@pytest.fixture(scope="session")
def iiwa_preset() -> Preset:
    """The paper's iiwa 14 case (``iiwa14_paper``); presets are immutable, so one per test run."""
    return load_preset("iiwa14_paper")


@pytest.fixture(scope="session")
def hold_preset() -> Preset:
    """The cheapest live preset (``iiwa14_hold``)."""
    return load_preset("iiwa14_hold")


@pytest.fixture
def live_session() -> Iterator[Callable[..., Any]]:
    """A factory of live sessions, ``live_session(preset, start=False, **kwargs)``; all are stopped after the test."""
    from server.live.session import LiveSession

    made: list[LiveSession] = []

    def make(preset: Preset | str = "iiwa14_hold", *, start: bool = False, **kwargs: Any) -> LiveSession:
        s = LiveSession(load_preset(preset) if isinstance(preset, str) else preset, **kwargs)
        made.append(s)
        if start:
            s.start()
        return s

    yield make
    for s in made:
        s.stop()


@dataclass(frozen=True)
class RrdContents:
    """What an .rrd holds, as plain arrays (see :func:`read_rrd_bytes`).

    Attributes:
        application_id: Of the (first) recording in the file.
        recording_id: Of the (first) recording in the file.
        n_blueprints: How many blueprint stores the file holds.
        series: Entity path (no leading slash) -> (t [s], values), the
            non-static scalar rows on the telemetry's timeline, in time order.
        static_paths: Entity paths with static data only or as well (styles).
    """

    application_id: str
    recording_id: str
    n_blueprints: int
    series: dict[str, tuple[np.ndarray, np.ndarray]]
    static_paths: frozenset[str]


def read_rrd_bytes(data: bytes) -> RrdContents:
    """Read back an .rrd built by ``telemetry.rrd_bytes`` or ``RerunStream.drain_rrd`` (its first recording)."""
    from rerun.chunk import RrdReader

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.rrd"
        path.write_bytes(data)
        reader = RrdReader(path)
        recs = reader.recordings()
        if not recs:
            raise ValueError("the .rrd holds no recording")
        times: dict[str, list[np.ndarray]] = {}
        values: dict[str, list[np.ndarray]] = {}
        static: set[str] = set()
        for chunk in reader.stream(store=recs[0]).to_chunks():
            entity = chunk.entity_path.lstrip("/")
            if chunk.is_static:
                static.add(entity)
                continue
            rb = chunk.to_record_batch()
            if TIMELINE not in rb.schema.names or "Scalars:scalars" not in rb.schema.names:
                continue
            t_ns = rb.column(TIMELINE).cast("int64").to_numpy()
            v = np.array([x[0] for x in rb.column("Scalars:scalars").to_pylist()], dtype=float)
            times.setdefault(entity, []).append(t_ns)
            values.setdefault(entity, []).append(v)
        series = {}
        for entity, ts in times.items():
            t_ns = np.concatenate(ts)
            order = np.argsort(t_ns, kind="stable")
            series[entity] = (t_ns[order] * 1e-9, np.concatenate(values[entity])[order])
        return RrdContents(
            application_id=recs[0].application_id,
            recording_id=recs[0].recording_id,
            n_blueprints=len(reader.blueprints()),
            series=series,
            static_paths=frozenset(static),
        )


@pytest.fixture
def read_rrd() -> Callable[[bytes], RrdContents]:
    """``read_rrd(data)``: the .rrd bytes as :class:`RrdContents`."""
    return read_rrd_bytes


class LoggedPlant:
    """A ``server.engine.plant.Plant`` that is not a ``MujocoPlant``: it drives one through the interface and logs each call.

    What a second kind of plant (a real arm over a network) looks like to a
    run: a run on it takes the reference path, through the interface alone.
    ``calls`` holds (verb, sample before, periods, thread name) of each call.
    """

    def __init__(self, config: PlantConfig) -> None:
        self._arm = MujocoPlant(config)
        self.calls: list[tuple[str, int, int, str]] = []  # (verb, sample before, periods, thread)
        self._k = 0

    def _log(self, verb: str, n: int = 0) -> None:
        self.calls.append((verb, self._k, n, threading.current_thread().name))

    # what a run reads
    n = property(lambda self: self._arm.n)
    joint_names = property(lambda self: self._arm.joint_names)
    dt = property(lambda self: self._arm.dt)
    torque_lo = property(lambda self: self._arm.torque_lo)
    torque_hi = property(lambda self: self._arm.torque_hi)
    xml = property(lambda self: self._arm.xml)
    model = property(lambda self: self._arm.model)
    q = property(lambda self: self._arm.q)
    dq = property(lambda self: self._arm.dq)
    time = property(lambda self: self._arm.time)
    warnings = property(lambda self: self._arm.warnings)

    @property
    def clips(self) -> int:
        return self._arm.clips

    # what a run does
    def reset(self, q0, dq0) -> None:
        self._log("reset")
        self._k = 0
        self._arm.reset(q0, dq0)

    def apply(self, u, n_samples):
        self._log("apply", n_samples)
        self._k += n_samples
        return self._arm.apply(u, n_samples)

    def set_disturbance(self, d, extra=None) -> None:
        self._log("set_disturbance")
        self._arm.set_disturbance(d, extra)

    def check(self) -> None:
        self._arm.check()


@pytest.fixture
def logged_plants() -> Callable[[Preset], LoggedPlant]:
    """A plant factory for ``LiveSession(plant=...)`` / ``Simulation(plant=...)``: a :class:`LoggedPlant` per call,
    the ones built in its ``built`` list."""
    built: list[LoggedPlant] = []

    def make(preset: Preset) -> LoggedPlant:
        built.append(LoggedPlant(plant_config(preset)))
        return built[-1]

    make.built = built  # type: ignore[attr-defined]
    return make
