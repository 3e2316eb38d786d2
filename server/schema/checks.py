"""The checks of a preset that span its sections, run by :class:`~server.schema.preset.Preset`'s validator.

A check that involves one section only is that section's own validator
(:mod:`server.schema.sections`); the ones here need two or more: the
per-joint lists against the robot's joint count, the trigger period
against the base period and the run, the reference and the initial state
inside the limits (:func:`controller.params.box_faults`, the one limit-box
rule), a baseline's constants, and, as a backstop, whatever
:mod:`controller.params` itself refuses.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import BaseModel
from pydantic.fields import FieldInfo

from controller.params import ParamError, box_faults, monitor_steps
from controller.reference import minjerk_profile
from server.schema.comparisons import baseline_params
from server.schema.fields import show_value
from server.schema.paths import extra_of
from server.schema.sections import _R_OFFSET, _TWO_PI, HoldReference, MinJerkReference, SineReference, TricuspidReference

if TYPE_CHECKING:
    from server.schema.preset import Preset

__all__ = ["cross_problems"]


def _joint_fields(model: BaseModel, prefix: str) -> Iterator[tuple[str, Any, bool, FieldInfo]]:
    """(path, value, rows) of every per-joint field of a section, present (not None)."""
    for name, fi in type(model).model_fields.items():
        kind = extra_of(fi).get("per_joint")
        value = getattr(model, name)
        if kind and value is not None:
            yield f"{prefix}.{name}", value, kind == "rows", fi
        elif isinstance(value, BaseModel):
            yield from _joint_fields(value, f"{prefix}.{name}")


def cross_problems(p: Preset) -> list[str]:
    """The problems of a preset whose sections are each valid, one line each (empty: none)."""
    n, model = p.n, p.plant.model
    lines: list[str] = []
    if p.baseline is not None:
        try:
            baseline_params(p)
        except ValueError as e:
            lines.append(f"baseline ({p.baseline.kind}): {e}")

    # 1. every per-joint list has n entries (nothing else is checkable otherwise)
    for section in type(p).model_fields:
        value = getattr(p, section)
        if not isinstance(value, BaseModel):
            continue
        for path, v, rows, fi in _joint_fields(value, section):
            allowed = extra_of(fi).get("allowed", "")
            items = list(enumerate(v)) if rows else [(None, v)]
            for i, row in items:
                if isinstance(row, tuple) and len(row) != n:
                    where = path if i is None else f"{path}[{i}]"
                    lines.append(
                        f"{where} = {show_value(row)}: has {len(row)} entries, expected {n} (one per joint of {model}); "
                        f"allowed: one number per joint, each in {allowed}"
                    )
    if lines:
        return lines

    lim = p.limits
    q_lo, q_hi = np.array(lim.q_lo), np.array(lim.q_hi)
    dq_lo, dq_hi = np.array(lim.dq_lo), np.array(lim.dq_hi)

    # 3. the monitoring period against the base period and the run length
    dt, duration, h = p.simulation.dt, p.simulation.duration, p.trigger.h
    try:
        monitor_steps(h, dt)
    except ParamError:
        k = max(1, math.floor(h / dt))
        lines.append(
            f"trigger.h = {show_value(h)}: is not a whole multiple of simulation.dt = {dt:g} s "
            f"(nearest: {k * dt:g} or {(k + 1) * dt:g} s); allowed: {dt:g}, {2 * dt:g}, {3 * dt:g}, ... s"
        )
    if h > duration:
        lines.append(
            f"trigger.h = {show_value(h)}: is longer than the run (simulation.duration = {duration:g} s); "
            f"allowed: {dt:g} .. {duration:g} s, a whole multiple of simulation.dt"
        )

    # 4. the reference stays inside the constraint box
    ref = p.reference
    q_r0: np.ndarray | None = None

    def inside_q(path: str, q: Sequence[float]) -> None:
        _, below, above = box_faults(q_lo, q_hi, q)
        for i, x in enumerate(q):
            if below[i] or above[i]:
                lines.append(
                    f"{path}[{i}] = {show_value(x)}: outside the joint limits; "
                    f"allowed: [{q_lo[i]:g}, {q_hi[i]:g}] rad (limits.q_lo[{i}] .. limits.q_hi[{i}])"
                )

    vmax = np.minimum(-dq_lo, dq_hi)
    if isinstance(ref, TricuspidReference):
        inside_q("reference.posture", ref.posture)
    elif isinstance(ref, HoldReference):
        inside_q("reference.q", ref.q)
        q_r0 = np.array(ref.q)
    elif isinstance(ref, MinJerkReference):
        m = len(ref.waypoints)  # one duration per segment: MinJerkReference checks it
        for j, w in enumerate(ref.waypoints):
            inside_q(f"reference.waypoints[{j}]", w)
        # Peak speed of a rest-to-rest segment: max ds/dtau (at tau = 1/2) |dq| / T_j.
        peak = float(minjerk_profile(np.array(0.5))[1])
        for j, T_j in enumerate(ref.durations[: m - 1]):
            dw = np.abs(np.subtract(ref.waypoints[j + 1], ref.waypoints[j]))
            v = peak * dw / T_j
            for i in np.nonzero(v > vmax)[0]:
                lines.append(
                    f"reference.durations[{j}] = {show_value(T_j)}: the segment peaks at {v[i]:.3g} rad/s on joint index {i}, "
                    f"beyond the velocity limit {vmax[i]:g} rad/s; allowed: >= {peak * dw[i] / vmax[i]:.3g} s"
                )
        q_r0 = np.array(ref.waypoints[0])
    elif isinstance(ref, SineReference):
        c, a = np.array(ref.center), np.array(ref.amplitude)
        phase = np.zeros(n) if ref.phase is None else np.array(ref.phase)
        inside_q("reference.center", c)
        for i in range(n):
            room = min(q_hi[i] - c[i], c[i] - q_lo[i])
            if q_lo[i] <= c[i] <= q_hi[i] and a[i] > room:
                lines.append(
                    f"reference.amplitude[{i}] = {show_value(a[i])}: center {c[i]:g} +- amplitude leaves the joint limits "
                    f"[{q_lo[i]:g}, {q_hi[i]:g}] rad; allowed: [0, {room:g}] rad"
                )
            w = _TWO_PI * ref.frequency_hz
            if a[i] * w > vmax[i]:
                lines.append(
                    f"reference.amplitude[{i}] = {show_value(a[i])}: peak speed 2 pi f a = {a[i] * w:.3g} rad/s exceeds the "
                    f"velocity limit {vmax[i]:g} rad/s at {ref.frequency_hz:g} Hz; allowed: [0, {vmax[i] / w:.3g}] rad"
                )
        q_r0 = c + a * np.sin(phase)

    # 5. the initial state inside the box (q_r(0) of a tricuspid needs IK: checked where it is built)
    off = p.initial.offset
    if q_r0 is not None:
        offv = np.array(off, dtype=float) if isinstance(off, tuple) else np.full(n, float(off))
        q0 = q_r0 + offv
        _, below, above = box_faults(q_lo, q_hi, q0)
        for i in range(n):
            if below[i] or above[i]:
                where = f"initial.offset[{i}]" if isinstance(off, tuple) else "initial.offset"
                lo = max(_R_OFFSET.lo, q_lo[i] - q_r0[i])
                hi = min(_R_OFFSET.hi, q_hi[i] - q_r0[i])
                lines.append(
                    f"{where} = {show_value(offv[i] if isinstance(off, tuple) else off)}: puts q(0)[{i}] = q_r(0)[{i}] + offset = "
                    f"{q0[i]:.4g} outside the joint limits [{q_lo[i]:g}, {q_hi[i]:g}] rad; "
                    + (
                        f"allowed: [{lo:.4g}, {hi:.4g}] rad for joint index {i}"
                        if lo <= hi
                        else "no offset fits: move the reference"
                    )
                )
    dq0 = p.initial.dq
    if dq0 is not None:
        dqv = np.array(dq0, dtype=float) if isinstance(dq0, tuple) else np.full(n, float(dq0))
        _, below, above = box_faults(dq_lo, dq_hi, dqv)
        for i in range(n):
            if below[i] or above[i]:
                where = f"initial.dq[{i}]" if isinstance(dq0, tuple) else "initial.dq"
                lines.append(
                    f"{where} = {show_value(float(dqv[i]))}: outside the velocity limits of joint index {i}; "
                    f"allowed: [{dq_lo[i]:g}, {dq_hi[i]:g}] rad/s"
                )

    # 6. backstop: whatever controller.params itself refuses
    if not lines:
        try:
            p.to_params()
        except ParamError as e:
            lines.append(str(e))
    return lines
