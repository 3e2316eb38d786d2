"""The argparse types of the ``petc`` flags: each parses its text and checks it is in range.

A bad value ends the command with argparse's usage line and a message that
names what is allowed (exit status 2): a duration in (0, 3600] [s], a port
1-65535, a speed 0.1-100 or ``max``, a host name, a token, a sample count.
"""

from __future__ import annotations

import argparse
import ipaddress
import math
import re
from typing import Any


def _positive_duration(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--duration {text!r} is not a number; allowed: (0, 3600] s") from None
    if not (0 < v <= 3600):
        raise argparse.ArgumentTypeError(f"--duration {text} is outside the allowed range (0, 3600] s")
    return v


def _in_range(parse: type, lo: float, hi: float, what: str, unit: str = ""):
    """An argparse type: ``parse(text)`` within [lo, hi], else a message naming what is allowed."""

    def check(text: str) -> Any:
        try:
            v = parse(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}; allowed: {lo:g}-{hi:g}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{text.strip()} is outside the allowed range {lo:g}-{hi:g}{unit}")
        return v

    return check


_port = _in_range(int, 1, 65535, "a port number")
_sessions = _in_range(int, 1, 200, "a whole number")
_minutes = _in_range(float, 1, 1440, "a number of minutes", " minutes")


_HOST_NAME = re.compile(
    r"(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*\.?"
)


def _host_name(text: str) -> str:
    if not _HOST_NAME.fullmatch(text):
        raise argparse.ArgumentTypeError(
            f"{text[:80]!r} is not a host name; allowed: a DNS name such as mylab-pc or mylab-pc.local (IP addresses need no flag)"
        )
    return text.lower()


def _fci_host(text: str) -> str:
    """``--fci``: the arm's address, an IP address (v4 or v6) or a host name."""
    try:
        return str(ipaddress.ip_address(text.strip()))
    except ValueError:
        pass
    if not _HOST_NAME.fullmatch(text.strip()):
        raise argparse.ArgumentTypeError(
            f"{text[:80]!r} is not an address; allowed: an IP address such as 172.16.0.2, or a host name"
        )
    return text.strip().lower()


def _speed(text: str) -> float:
    if text.strip().lower() in ("max", "inf"):
        return math.inf
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number; allowed: 0.1-100 or max") from None
    if not 0.1 <= v <= 100:
        raise argparse.ArgumentTypeError(f"{text} is outside the allowed range 0.1-100 (or max)")
    return v


def _token(text: str) -> str:
    if not re.fullmatch(r"[A-Za-z0-9_-]{16,128}", text):
        raise argparse.ArgumentTypeError(
            "a token of 16-128 letters, digits, '-' or '_' (e.g. from: python -c 'import secrets; print(secrets.token_urlsafe(16))')"
        )
    return text


def _samples(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number; allowed: 100-1000000") from None
    if not 100 <= v <= 1_000_000:
        raise argparse.ArgumentTypeError(f"{v} is outside the allowed range 100-1000000")
    return v
