"""What every ``petc`` command shares: the exit statuses and the progress bar."""

from __future__ import annotations

import sys
import time

EXIT_BAD_INPUT = 2
"""Exit status for bad input (an unknown preset, a value out of range, a malformed file)."""
EXIT_FAILED = 1
"""Exit status for a run or study that failed."""


class _Progress:
    """A one-line progress bar on stderr, shown only on a terminal and only
    once a run has taken longer than ``after_s``."""

    def __init__(self, label: str, *, after_s: float = 1.0, stream=None) -> None:
        self.stream = stream or sys.stderr
        self.label = label
        self.after_s = after_s
        self.t0 = time.perf_counter()
        self.enabled = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.shown = False

    def __call__(self, frac: float) -> None:
        if not self.enabled or time.perf_counter() - self.t0 < self.after_s:
            return
        width = 30
        fill = int(round(frac * width))
        self.stream.write(f"\r{self.label} [{'#' * fill}{'.' * (width - fill)}] {100 * frac:5.1f}%")
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()
