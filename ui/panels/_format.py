"""The dashboard's number formatters: :mod:`server.schema.units` with the page's dash for a missing figure."""

from __future__ import annotations

from server.schema import units

__all__ = ["DASH", "fmt", "ms", "g4"]

DASH = "–"
"""Shown for a value that is missing or not finite (the reports' ``-`` as an en dash)."""


def fmt(x: float | None, unit: str = "", digits: int = 3) -> str:
    """``x`` to ``digits`` significant digits with its unit (``"0.012 s"``), or a dash."""
    return units.fmt(x, f".{digits}g", unit=unit, missing=DASH)


def ms(x: float | None) -> str:
    """A time in seconds as milliseconds to 3 significant digits (``0.0002`` -> ``"0.2"``), or a dash."""
    return units.fmt_ms(x, missing=DASH)


def g4(x: float | None) -> str:
    """``x`` to 4 significant digits (``inf`` and ``nan`` as such: a bound can be infinite), or a dash for None."""
    return DASH if x is None else f"{x:.4g}"
