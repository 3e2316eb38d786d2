"""Time-base generator of the prescribed time T (eq:petc_TBG).

p1 and p2 are quintic polynomials on [0, T] with p1(0) = 1, p1'(0) = 0,
p2(0) = 0, p2'(0) = 1, and p1, p2 and their first two derivatives zero at
t = T; both are 0 for t > T. They shape the transformed error of
eq:petc_transformed_error so that eps(0) = 0 and eps = e once t >= T.
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["TBG", "tbg"]


class TBG(NamedTuple):
    """Values of the time-base generator at one time (all dimensionless
    except p2 [s], dp1 [1/s], ddp1 [1/s^2], ddp2 [1/s])."""

    p1: float
    dp1: float
    ddp1: float
    p2: float
    dp2: float
    ddp2: float


_ZERO = TBG(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def tbg(t: float, T: float) -> TBG:
    """Evaluate eq:petc_TBG and its first two time derivatives.

    Args:
        t: [s] Time since the start of the run, t >= 0.
        T: [s] Prescribed time, T > 0.

    Returns:
        p1, p1', p1'', p2, p2', p2'' at t; all zero for t > T.
    """
    if t > T:
        return _ZERO
    s = t / T
    s2 = s * s
    s3 = s2 * s
    s4 = s3 * s
    s5 = s4 * s
    return TBG(
        p1=-6.0 * s5 + 15.0 * s4 - 10.0 * s3 + 1.0,
        dp1=(-30.0 * s4 + 60.0 * s3 - 30.0 * s2) / T,
        ddp1=(-120.0 * s3 + 180.0 * s2 - 60.0 * s) / (T * T),
        p2=T * (-3.0 * s5 + 8.0 * s4 - 6.0 * s3 + s),
        dp2=-15.0 * s4 + 32.0 * s3 - 18.0 * s2 + 1.0,
        ddp2=(-60.0 * s3 + 96.0 * s2 - 36.0 * s) / T,
    )
