"""Ours against the paper's figures: every difference of more than a factor 2, and where it is explained.

:func:`differences` gives a sentence per figure (transmission [%], mean /
min / max inter-event time [ms], the steady-state RMSE per joint [deg],
[deg/s]) that differs from the paper's by more than the factor, either way,
with where ``docs/paper-map.md`` (§7, or §8-9 for the baselines) explains
it, or that it does not (:func:`_explain`).
"""

from __future__ import annotations

from collections.abc import Sequence

from server.schema.units import is_finite
from server.studies.reproduce.cases import Case

_SCALARS = (
    ("transmission_pct", "transmission", "%", 1.0),
    ("iet_mean_s", "mean IET", "ms", 1e3),
    ("iet_min_s", "min IET", "ms", 1e3),
    ("iet_max_s", "max IET", "ms", 1e3),
)
_JOINTWISE = (("rmse_q_deg", "steady-state RMSE of q", "deg"), ("rmse_dq_deg_s", "steady-state RMSE of dq", "deg/s"))


def _half_unit(values: Sequence[float]) -> float:
    """Half the last printed digit of the paper's figures (0.000 means < 0.0005)."""
    decimals = 0
    for v in values:
        s = repr(float(v))
        if "e" in s:
            return 0.0
        decimals = max(decimals, len(s.split(".")[1].rstrip("0")) if "." in s else 0)
    return 0.5 * 10.0 ** (-max(decimals, 1))


def _explain(c: Case, key: str, larger: bool) -> str:
    """Where ``docs/paper-map.md`` (§7, or §8-9 for the baselines) explains a difference, or that it does not."""
    if c.role == "baseline":
        return (
            "paper-map §7 does not cover the baselines: they are re-implemented with a reconstructed structure and a "
            "guessed parameter mapping (paper-map §8.1-8.2, §9.1-9.2) on our plant, the same plant on which "
            "the proposed law already differs from the paper (paper-map §7, items 3-5)"
        )
    if c.family == "iiwa":
        if key in ("transmission_pct",) and larger or key in ("iet_mean_s", "iet_max_s") and not larger:
            return (
                "paper-map §7 (items 3-5): joint 2's lightly damped mode (K_2 = 8000) re-triggers within a few monitoring "
                "periods of each event; neither the inertial set, the start-up offset, the reference nor the "
                "integrator explains the gap, plant dissipation does (joint damping 20 N m s/rad gives about 8 % "
                "and a mean / max IET of 1.2 / 9.6 ms): the paper's plant was most likely more dissipative than MuJoCo's"
            )
        if key == "rmse_q_deg":
            return (
                "the paper's figures come from the authors' own model and tricuspid, whose size, period and plane "
                "it does not give (paper-map §6A and its closing note); paper-map §7 (item 4) found the same pattern: about "
                "0.036 deg on joints 2 and 4 (gravity bias), <= 0.004 deg on the others"
            )
        if key == "rmse_dq_deg_s":
            return (
                "the velocity error depends on the plant's dissipation and the reference's speed, neither given in "
                "the paper (paper-map §7, items 3 and 5: <= 0.4 deg/s here, lower still with more damping)"
            )
        if key == "iet_min_s":
            return "see claim 4"
    if c.family == "fr3":
        if (
            (key == "transmission_pct" and not larger)
            or (key in ("iet_mean_s", "iet_min_s", "iet_max_s") and larger)
            or (key == "rmse_dq_deg_s" and not larger)
        ):
            if not c.noise:
                return (
                    "paper-map §7 (item 6): the robot's transmission, its MIET = h and its velocity RMSE of 1-5 deg/s "
                    "are a property of real sensor noise, which this run does not model (simulation.noise is 0); "
                    "a velocity noise of 0.0075-0.02 rad/s (`--set simulation.noise.dq_std=...`) brings the "
                    "simulation to the robot's figures (README, Reproduction)"
                )
        if key == "rmse_q_deg":
            return (
                "paper-map §7 (item 6): the noise-free simulated FR3 tracks to 0.04-0.11 deg (<= 0.20 deg with the "
                "unmodelled payload); the paper's minimum-jerk waypoints and durations are not given"
            )
    return "paper-map §7 does not explain this difference"


def _differences(c: Case, factor: float = 2.0) -> list[tuple[str, str]]:
    """(clause, why) per figure where ours and the paper's differ by more than ``factor``."""
    if not c.ok or not c.paper:
        return []
    m, p = c.metrics, c.paper
    out = []
    for key, what, unit, scale in _SCALARS:
        ours, theirs = m.get(key), p.get(key)
        if not (is_finite(ours) and is_finite(theirs)) or float(theirs) <= 0 or float(ours) <= 0:
            continue
        r = float(ours) / float(theirs)
        if r > factor or r < 1 / factor:
            larger = r > 1
            out.append(
                (
                    f"{what} {float(ours) * scale:.3g} {unit} against the paper's {float(theirs) * scale:.3g} {unit} "
                    f"({r:.3g} times, {'larger' if larger else 'smaller'})",
                    _explain(c, key, larger),
                )
            )
    for key, what, unit in _JOINTWISE:
        ours, theirs = m.get(key), p.get(key)
        if not ours or not theirs or len(ours) != len(theirs):
            continue
        half = _half_unit(theirs)
        bigger, smaller = [], []
        for j, (a, b) in enumerate(zip(ours, theirs)):
            if not (is_finite(a) and is_finite(b)):
                continue
            a, b = float(a), float(b)
            if b <= 0:  # the paper printed 0.000: its value is below half the last digit
                if half > 0 and a > factor * half:
                    bigger.append(f"j{j + 1} ({a:.3g} against {b:g}, i.e. < {half:g})")
                continue
            r = a / b
            if r > factor:
                bigger.append(f"j{j + 1} ({a:.3g} against {b:g}, x{r:.3g})")
            elif r < 1 / factor:
                smaller.append(f"j{j + 1} ({a:.3g} against {b:g}, x{r:.3g})")
        for joints, larger in ((bigger, True), (smaller, False)):
            if joints:
                out.append(
                    (
                        f"{what} [{unit}] more than {factor:g} times {'larger' if larger else 'smaller'} "
                        f"than the paper's on {', '.join(joints)}",
                        _explain(c, key, larger),
                    )
                )
    return out


def differences(c: Case, factor: float = 2.0) -> list[str]:
    """A sentence per figure where ours and the paper's differ by more than ``factor`` (either way),
    with where ``docs/paper-map.md`` §7 explains it (or that it does not)."""
    return [f"{c.method}: {clause}. Why: {why}." for clause, why in _differences(c, factor)]
