"""Small helpers shared by the tests of the live parts (importable as ``helpers``)."""

from __future__ import annotations

import time
from typing import Any, Callable


def wait_for(pred: Callable[[], Any], timeout: float = 20.0, what: str = "condition", poll_s: float = 0.005) -> Any:
    """Poll ``pred()`` until it returns something true, and return that; fail after ``timeout`` [s]."""
    t0 = time.monotonic()
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(poll_s)
