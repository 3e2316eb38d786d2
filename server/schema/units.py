"""Numbers and units as shown to a reader: the small formatters of tables and reports.

Pure (stdlib and ``controller.params`` only). The CLI's run summary
(``server/cli/run_commands.py``), ``petc reproduce`` and ``petc sweep-h`` print through
these, so a missing or undefined figure reads the same everywhere: ``-``.
Messages about parameter ranges use :func:`format_number` (``%g``, with
``inf``/``-inf``), the one ``controller.params`` defines.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

from controller.params import format_number

__all__ = ["MISSING", "format_number", "as_float", "is_finite", "fmt", "fmt_ms", "fmt_list"]

MISSING = "-"
"""What a table shows for a figure that is absent (None) or undefined (nan, inf)."""


def as_float(v: Any) -> float:
    """``v`` as a float; None becomes nan (an absent figure)."""
    return math.nan if v is None else float(v)


def is_finite(v: Any) -> bool:
    """Whether ``v`` is a figure to print: not None, and finite."""
    return v is not None and math.isfinite(float(v))


def fmt(v: Any, spec: str = ".3g", *, unit: str = "", missing: str = MISSING) -> str:
    """``v`` with the format ``spec`` (and `` unit`` after it), or ``missing`` when absent or not finite."""
    if not is_finite(v):
        return missing
    text = format(float(v), spec)
    return f"{text} {unit}" if unit else text


def fmt_ms(v: Any, spec: str = ".3g", *, missing: str = MISSING) -> str:
    """[s] shown in milliseconds (3 significant digits by default), or ``missing``."""
    return format(1e3 * float(v), spec) if is_finite(v) else missing


def fmt_list(vals: Iterable[Any], spec: str = ".3g") -> str:
    """Comma-separated :func:`fmt` of each value (a per-joint row)."""
    return ", ".join(fmt(v, spec) for v in vals)
