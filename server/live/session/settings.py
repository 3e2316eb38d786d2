"""The live session's settings: configured, in force, pending until a reset, locked, last changed.

Four presets describe a live run's settings at any moment:

- **configured**: what the user set, every change included (what the next
  reset runs, what "Export YAML" writes);
- **in force** (``running``): what the loop simulates with now;
- **loaded**: the preset last loaded whole, before any edit (a run's summary
  names the fields changed against it);
- **pending live**: what a queued :class:`~server.live.session.commands.ApplyLive`
  puts in force at the next monitoring instant (held by the command queue).

A change of a field under :data:`~server.schema.LIVE_PATHS` (gains, trigger,
limits, disturbance) is put in force at the next monitoring instant; any
other field waits for a reset and is listed in :attr:`Settings.pending_reset`.
The instructor of a classroom may lock fields (:attr:`Settings.locks`).
"""

from __future__ import annotations

import copy
import time
from collections.abc import Mapping, Sequence
from typing import Any

from server.engine.simulation import run_nbytes
from server.schema import LIVE_PATHS, Preset, PresetError, check_structure, is_live_path, preset_from_dict, read_path, set_path
from server.schema.paths import PathError, field_info

__all__ = ["MAX_LIVE_SAMPLES", "check_live_run", "longest_live_s", "FieldLocked", "check_lock_paths", "Settings", "changed_paths"]

MAX_LIVE_SAMPLES = 1_000_000
"""Most base samples of a live run (simulation.duration / simulation.dt).

A run's record is allocated whole at a reset, about 0.65 KB a sample (plus
the reference), so this bounds a live run at about 1 GB: 100 s at dt = 0.1 ms,
1000 s at 1 ms. Without it a REST body within the schema's ranges (3600 s at
dt = 1 us) asked for terabytes. ``petc simulate`` has no such limit."""


MEMORY_SHARE = "half the machine's memory over --max-sessions"
"""What a classroom seat's bytes are of when its records are in memory (:func:`check_live_run`'s ``held_on``)."""


def check_live_run(preset: Preset, max_bytes: int | None = None, *, held_on: str | None = None) -> None:
    """Refuse a preset too long to run live (:data:`MAX_LIVE_SAMPLES`, and a record over ``max_bytes``).

    Args:
        preset: The settings of the run.
        max_bytes: [bytes] What the run may hold (``server.engine.simulation.run_nbytes``), a classroom
            seat's share of the machine's memory (or of the disk its records spill to); None: no limit but the samples.
        held_on: What ``max_bytes`` is a share of, as the refusal says it; None: :data:`MEMORY_SHARE`.

    Raises:
        PresetError: naming ``simulation.duration`` and the longest allowed at its dt.
    """
    dt, duration = preset.simulation.dt, preset.simulation.duration
    samples = int(round(duration / dt))
    if samples <= MAX_LIVE_SAMPLES:
        if max_bytes is not None:
            _check_bytes(preset, max_bytes, held_on or MEMORY_SHARE)
        return
    line = (
        f"simulation.duration = {duration:g}: with simulation.dt = {dt:g} s the run has {samples:,} samples, "
        f"and a live run holds at most MAX_LIVE_SAMPLES = {MAX_LIVE_SAMPLES:,} (about 1 GB of record); "
        f"allowed: (0, {MAX_LIVE_SAMPLES * dt:g}] s at this dt (petc simulate runs longer ones)"
    )
    raise PresetError.one(line)


def longest_live_s(preset: Preset, max_bytes: int | None = None) -> float:
    """[s] The longest ``simulation.duration`` of ``preset`` a live run allows (at its dt, within ``max_bytes``)."""
    dt = preset.simulation.dt
    per_sample = run_nbytes(preset) / max(1, int(round(preset.simulation.duration / dt)))
    samples = MAX_LIVE_SAMPLES if max_bytes is None else min(MAX_LIVE_SAMPLES, int(max_bytes / per_sample) - 2)
    return max(0, samples) * dt


def _check_bytes(preset: Preset, max_bytes: int, held_on: str) -> None:
    need = run_nbytes(preset)
    if need <= max_bytes:
        return
    s = preset.simulation
    raise PresetError.one(
        f"simulation.duration = {s.duration:g}: the run's record would take {need / 2**20:.0f} MB, and a seat of "
        f"this classroom holds {max_bytes / 2**20:.0f} MB ({held_on}); "
        f"allowed: (0, {longest_live_s(preset, max_bytes):.4g}] s at simulation.dt = {s.dt:g} s and trigger.h = {preset.trigger.h:g} s"
    )


class FieldLocked(PresetError):
    """A change of a setting the instructor locked (REST: 403)."""


def check_lock_paths(paths: Sequence[str]) -> None:
    """Raise a ``PresetError`` naming each of ``paths`` that is not a field or section of the preset schema."""
    bad = []
    for p in paths:
        try:
            field_info(p)
        except (KeyError, PathError, TypeError, AttributeError):
            bad.append(p)
    if bad:
        raise PresetError.one(f"locks: {', '.join(map(repr, bad))}: not a field of the schema (e.g. 'trigger.alpha')")


def _merge(base: dict[str, Any], body: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``body`` merged in, section by section (a new ``kind`` of reference or baseline replaces the section)."""
    out = copy.deepcopy(base)
    for k, v in body.items():
        cur = out.get(k)
        if isinstance(v, Mapping) and isinstance(cur, dict):
            if "kind" in v and v["kind"] != cur.get("kind"):  # another reference or baseline kind: a new section
                out[k] = dict(v)
            else:
                out[k] = _merge(cur, v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _leaves(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, Mapping):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_leaves(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: d}


def changed_paths(a: Preset, b: Preset) -> list[str]:
    """The dotted paths of the leaves that differ between ``a`` and ``b`` (resolved), sorted."""
    la, lb = _leaves(a.resolved()), _leaves(b.resolved())
    return sorted(k for k in la.keys() | lb.keys() if la.get(k) != lb.get(k))


def _shown_change(configured: Preset, path: str) -> str:
    """``path = value`` in a few characters (a long list is cut; a field the change removed, such as a
    constant of another comparison controller, reads ``removed``)."""
    try:
        v = read_path(configured, path)
    except (AttributeError, KeyError, IndexError, PathError):
        return f"{path} removed"
    text = v.model_dump_json() if hasattr(v, "model_dump_json") else str(v)
    return f"{path} = {text if len(text) <= 40 else text[:37] + '...'}"


class Settings:
    """The configured and in-force settings of a live run, the locks and the last change.

    Args:
        preset: The settings to start with (configured and in force).

    Not thread-safe by itself: the session calls every method with its state
    lock held, so a change is validated and accepted against one state.
    """

    def __init__(self, preset: Preset) -> None:
        self.configured: Preset = preset
        """The settings as the user set them (what the next reset runs; live changes included)."""
        self.running: Preset = preset
        """The settings in force in the run being simulated."""
        self.loaded: Preset = preset
        """The preset last loaded whole (the first one, a shipped or user preset, a study point): what the
        configured settings were edited from."""
        self.loads = 0
        """How many times a preset was loaded whole (the same one again counts: the page follows each load)."""
        self.pending_reset: tuple[str, ...] = ()
        """Dotted paths whose change waits for a reset."""
        self.locks: frozenset[str] = frozenset()
        """Dotted paths nobody but the instructor may change."""
        self.last_change: tuple[float, str] | None = None
        """(``time.time()``, what) of the last accepted change of the settings, or None."""

    def merged(self, body: Mapping[str, Any]) -> Preset:
        """The configured settings with the partial nested ``body`` merged in, validated whole.

        Raises:
            PresetError: the body is not a mapping of sections, or names a bad field or value.
        """
        if not isinstance(body, Mapping):
            raise PresetError(
                f"the body must be a mapping of sections, e.g. {{'trigger': {{'alpha': 0.05}}}}, got {type(body).__name__}"
            )
        check_structure(body, "patch")  # before any copy: a hostile body must not exhaust the stack
        return preset_from_dict(_merge(self.configured.model_dump(mode="json"), body), source="patch")

    def set_locks(self, paths: Sequence[str]) -> None:
        """Lock these paths (a field or a whole section of the schema); an empty list unlocks all.

        Raises:
            PresetError: a path that is not a field or section of the schema (nothing changes).
        """
        check_lock_paths(paths)
        self.locks = frozenset(paths)

    def check_locks(self, preset: Preset) -> None:
        """Raise :class:`FieldLocked` if ``preset`` differs from the configured settings at a locked path."""
        changed = sorted(p for p in self.locks if read_path(preset, p) != read_path(self.configured, p))
        if changed:
            raise FieldLocked.one(
                f"{', '.join(changed)}: locked by the instructor during this exercise; nothing changed"
                + (f" (locked: {', '.join(sorted(self.locks))})" if set(changed) != self.locks else "")
            )

    def accept(self, configured: Preset, *, pending_live: Preset | None, xi_norm: float | None) -> Preset | None:
        """Take ``configured`` as the configured settings.

        Args:
            configured: The new configured settings (validated).
            pending_live: The settings a queued live change puts in force, if one waits.
            xi_norm: ||xi|| at the last monitoring instant while a run is under
                way (started, not ended), else None.

        Returns:
            The settings a live change puts in force from the next monitoring
            instant (those in force, or ``pending_live``, with every live field
            of ``configured``), or None when no live field changed.

        Raises:
            PresetError: omega changed to at most ``xi_norm`` (the barrier of
                eq:petc_control_policy would be breached at once); nothing changes.
        """
        changed = changed_paths(self.configured, configured)
        in_force = None
        if any(is_live_path(p) for p in changed):
            base = pending_live or self.running
            merged = base.model_dump(mode="json")
            new = configured.model_dump(mode="json")
            for path in LIVE_PATHS:  # the live fields from the new settings, the rest as running
                set_path(merged, path, read_path(new, path))
            in_force = preset_from_dict(merged, source="patch")
            omega = in_force.controller.omega
            # Only a change of omega is checked: other changes must not be refused
            # because the run already breached the barrier.
            if omega != base.controller.omega and xi_norm is not None and omega <= xi_norm:
                raise PresetError(
                    f"controller.omega = {omega:g} must exceed the current ||xi|| = {xi_norm:.4g} "
                    f"(the barrier of eq:petc_control_policy); the loop runs on with omega = "
                    f"{self.running.controller.omega:g}",
                    problems=[f"controller.omega = {omega:g}: allowed: > current ||xi|| = {xi_norm:.4g}"],
                )
        self.configured = configured
        if changed:
            shown = ", ".join(_shown_change(configured, p) for p in changed[:3])
            self.last_change = (time.time(), shown + (f" (+{len(changed) - 3} more)" if len(changed) > 3 else ""))
        return in_force

    def update_pending_reset(self, pending_live: Preset | None) -> None:
        """List the configured changes that wait for a reset (against ``pending_live``, else the settings in force)."""
        base = pending_live or self.running
        self.pending_reset = tuple(p for p in changed_paths(base, self.configured) if not is_live_path(p))
