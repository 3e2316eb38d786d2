"""Fixtures shared by the tests: presets, a live session factory and ``wait_for``.

The tests stand in folders that mirror the packages (``controller/``,
``schema/``, ``engine/``, ``studies/``, ``live/``, ``ui/``); the CLI's tests
are at the top.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from server.schema import Preset, load_preset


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
