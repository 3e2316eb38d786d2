"""The small number formatters of the dashboard's texts (one place for the UI)."""

from __future__ import annotations

import math

__all__ = ["DASH", "fmt", "ms", "g4"]

DASH = "–"
"""Shown for a value that is missing or not finite."""


def _missing(x: float | None) -> bool:
    return x is None or not math.isfinite(x)


def fmt(x: float | None, unit: str = "", digits: int = 3) -> str:
    """``x`` to ``digits`` significant digits with its unit (``"0.012 s"``), or a dash."""
    if _missing(x):
        return DASH
    return f"{x:.{digits}g}{(' ' + unit) if unit else ''}"


def ms(x: float | None) -> str:
    """A time in seconds as milliseconds to 3 significant digits (``0.0002`` -> ``"0.2"``), or a dash."""
    return DASH if _missing(x) else f"{1e3 * x:.3g}"


def g4(x: float | None) -> str:
    """``x`` to 4 significant digits, or a dash for None."""
    return DASH if x is None else f"{x:.4g}"
