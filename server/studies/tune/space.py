"""The search space: which preset fields a study searches, over which intervals, and what a trial's parameters set.

A :class:`Dim` is one searched setting. :func:`build_space` builds the space
from the schema's field metadata (``server.schema.paths.field_meta``): each
field of :data:`DEFAULT_FIELDS` (or those asked for) over its allowed range,
an open 0 raised to :data:`OPEN_FLOOR` x the upper bound, on a log scale when
the range spans :data:`LOG_DECADES` decades; a space file
(:func:`load_space_file`) narrows, widens or fixes a field. ``trigger.h`` is
searched as whole multiples of ``simulation.dt`` (h = k dt [s], k = 1, 2, ...);
the per-joint ``controller.K`` as one scale of the preset's K.
:func:`settings_of` turns a trial's optuna parameters back into preset
fields (h [s], K per joint).

Only the gains are searched (:data:`TUNABLE_SECTIONS`): the plant, the limits
and the reference are the problem, not the answer.
"""

from __future__ import annotations

import difflib
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from server.schema import PresetError
from server.schema.paths import field_meta, read_path, split_path
from server.studies.tune.errors import TuneError

if TYPE_CHECKING:
    import optuna

    from server.schema import Preset


def _default_fields() -> tuple[str, ...]:
    from server.schema.paths import iter_fields

    return tuple(m.path for m in iter_fields() if m.tune)


DEFAULT_FIELDS = _default_fields()
"""The fields searched by default: those the schema marks ``tune`` (K, rho, omega, gamma1, gamma2, h, alpha,
beta0); ``controller.K`` is searched as one scale of the preset's per-joint K."""

OPEN_FLOOR = 1e-4
"""A range open at 0 (``trigger.alpha`` (0, 1), ``controller.rho`` (0, 1000]) is searched from
``OPEN_FLOOR`` x its upper bound: a log scale needs a positive lower end."""

LOG_DECADES = 2.0
"""A range is searched on a log scale when it spans at least this many decades (hi / lo >= 100)."""

TUNABLE_SECTIONS = ("controller", "trigger")
"""A space file may search the numeric fields of these sections (the gains); plant, limits and the
reference are the problem, not the answer."""


@dataclass(frozen=True)
class Dim:
    """One searched setting.

    Attributes:
        path: The preset field (``"trigger.alpha"``; ``"controller.K"`` for the K scale).
        kind: ``"float"`` (the value itself), ``"steps"`` (``trigger.h`` = k dt, k whole) or
            ``"scale"`` (per-joint K = scale x the preset's K).
        lo, hi: The searched interval (of k for ``"steps"``, of the scale for ``"scale"``).
        log: Sampled on a log scale.
    """

    path: str
    kind: str
    lo: float
    hi: float
    log: bool

    @property
    def name(self) -> str:
        """The optuna parameter's name (and the CSV's column): the path, ``trigger.h_steps`` or ``controller.K_scale``."""
        return {"steps": f"{self.path}_steps", "scale": f"{self.path}_scale"}.get(self.kind, self.path)

    def suggest(self, trial: optuna.Trial) -> float | int:
        if self.kind == "steps":
            return trial.suggest_int(self.name, int(self.lo), int(self.hi), log=self.log)
        return trial.suggest_float(self.name, self.lo, self.hi, log=self.log)

    def describe(self, dt: float) -> str:
        scale = "log" if self.log else "linear"
        if self.kind == "steps":
            return f"{self.path} = k dt, k in [{int(self.lo)}, {int(self.hi)}] ({self.lo * dt:g} .. {self.hi * dt:g} s, {scale})"
        if self.kind == "scale":
            return f"{self.path} = s x the preset's, s in [{self.lo:.4g}, {self.hi:.4g}] ({scale})"
        return f"{self.path} in [{self.lo:.4g}, {self.hi:.4g}] ({scale})"

    def as_dict(self) -> dict[str, Any]:
        return {"path": self.path, "kind": self.kind, "lo": self.lo, "hi": self.hi, "log": self.log}


def _allowed_interval(path: str, preset: Preset) -> tuple[str, float, float, bool, bool, str]:
    """(kind, lo, hi, lo_open, hi_open, text) of what ``path`` allows in the units searched."""
    try:
        meta = field_meta(path)
    except KeyError:
        raise TuneError(f"unknown field {path!r}") from None
    rng = meta.range
    if rng is None or meta.choices or split_path(path)[0] not in TUNABLE_SECTIONS:
        raise TuneError(f"{path} is not a searchable number")
    dt = float(preset.simulation.dt)
    if path == "trigger.h":
        k_hi = int(math.floor(min(rng.hi, float(preset.simulation.duration)) / dt + 1e-9))
        return "steps", 1, k_hi, False, False, f"whole multiples of dt = {dt:g} s in {rng.describe()} (k = 1 .. {k_hi})"
    if meta.per_joint:
        if path != "controller.K":
            raise TuneError(f"{path} is per joint: only controller.K is searched per joint (as one scale)")
        k = [float(v) for v in preset.controller.K]
        top = rng.hi / max(k)
        return "scale", 0.0, top, True, False, f"a scale s of the preset's K with s K in {rng.describe()}: s in (0, {top:.6g}]"
    return "float", rng.lo, rng.hi, rng.lo_open, rng.hi_open, rng.describe()


def _default_dim(path: str, preset: Preset) -> Dim:
    kind, lo, hi, lo_open, hi_open, _ = _allowed_interval(path, preset)
    if kind == "steps":
        return Dim(path, kind, lo, hi, hi / lo >= 10**LOG_DECADES)
    if lo_open and lo <= 0:
        lo = OPEN_FLOOR * hi
    if hi_open:
        hi = hi * (1 - 1e-9)
    return Dim(path, kind, lo, hi, lo > 0 and hi / lo >= 10**LOG_DECADES)


def _dim_from_spec(path: str, spec: Any, preset: Preset) -> Dim | None:
    """The Dim of one space-file entry (None: ``fixed``); refuses a range outside the schema's."""
    kind, a_lo, a_hi, lo_open, hi_open, allowed = _allowed_interval(path, preset)
    if spec == "fixed" or spec is False:
        return None
    log = None
    if isinstance(spec, (list, tuple)) and len(spec) == 2:
        lo, hi = spec
    elif isinstance(spec, Mapping) and set(spec) <= {"lo", "hi", "log"} and {"lo", "hi"} <= set(spec):
        lo, hi, log = spec["lo"], spec["hi"], spec.get("log")
    else:
        raise TuneError(f"{path}: expected [lo, hi], {{lo: .., hi: .., log: true|false}} or fixed, got {spec!r}")
    for what, v in (("lo", lo), ("hi", hi)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise TuneError(f"{path}: {what} = {v!r} is not a number; allowed: {allowed}")
    if log is not None and not isinstance(log, bool):
        raise TuneError(f"{path}: log = {log!r}; allowed: true, false")
    lo, hi = float(lo), float(hi)
    if not lo < hi:
        raise TuneError(f"{path}: lo = {lo:g} must be below hi = {hi:g}")
    if kind == "steps":
        dt = float(preset.simulation.dt)
        k_lo, k_hi = round(lo / dt), round(hi / dt)
        if abs(k_lo * dt - lo) > 1e-6 * dt or abs(k_hi * dt - hi) > 1e-6 * dt:
            raise TuneError(f"{path}: [{lo:g}, {hi:g}] s must be whole multiples of dt = {dt:g} s; allowed: {allowed}")
        if k_lo < a_lo or k_hi > a_hi:
            raise TuneError(f"{path}: [{lo:g}, {hi:g}] s is outside the allowed range: {allowed}")
        return Dim(path, kind, k_lo, k_hi, bool(log) if log is not None else k_hi / k_lo >= 10**LOG_DECADES)
    bad_lo = lo <= a_lo if lo_open else lo < a_lo
    bad_hi = hi >= a_hi if hi_open else hi > a_hi
    if bad_lo or bad_hi:
        raise TuneError(f"{path}: [{lo:g}, {hi:g}] is outside the allowed range {allowed}")
    if log is True and lo <= 0:
        raise TuneError(f"{path}: a log scale needs lo > 0, got {lo:g}")
    return Dim(path, kind, lo, hi, bool(log) if log is not None else (lo > 0 and hi / lo >= 10**LOG_DECADES))


def build_space(
    preset: Preset, spec: Mapping[str, Any] | None = None, *, fields: Sequence[str] | None = None, source: str = "space"
) -> list[Dim]:
    """The search space: ``fields`` (default :data:`DEFAULT_FIELDS`) over their allowed ranges, then ``spec``.

    A field's default range is the schema's (``field_meta(path).range``), an
    open 0 raised to :data:`OPEN_FLOOR` x the upper bound, on a log scale
    when it spans :data:`LOG_DECADES` decades; ``trigger.h`` is k dt with k
    from 1 to the schema's bound (or the run's length); ``controller.K`` is
    one scale of the preset's K, up to the schema's bound over its largest
    element. ``spec`` (a space file's mapping, :func:`load_space_file`)
    gives a field ``[lo, hi]``, ``{lo, hi, log}`` (h in seconds) or
    ``fixed`` (kept at the preset's value); a field it names that is not in
    ``fields`` is added. ``source`` begins the messages (``"--space FILE"``).

    Raises:
        TuneError: an unknown or unsearchable field, a range outside the schema's, an empty space.
    """
    if preset.baseline is not None:
        raise TuneError(
            f"preset {preset.name!r} runs the comparison controller {preset.baseline.kind!r}; petc tune tunes the paper's law"
        )
    dims: dict[str, Dim | None] = {p: _default_dim(p, preset) for p in (DEFAULT_FIELDS if fields is None else fields)}
    for path, s in (spec or {}).items():
        if not isinstance(path, str):
            raise TuneError(f"a space file's keys are field paths (e.g. trigger.alpha), got {path!r}")
        try:
            dims[path] = _dim_from_spec(path, s, preset)
        except TuneError as e:
            hint = ""
            if str(e).startswith("unknown field"):
                near = difflib.get_close_matches(path, searchable_fields(), n=1)
                hint = (f" (did you mean {near[0]}?)" if near else "") + f"; searchable: {', '.join(searchable_fields())}"
            raise TuneError(f"{source}: {e}{hint}") from None
    out = [d for d in dims.values() if d is not None]
    if not out:
        raise TuneError("the search space is empty: every field is fixed")
    return out


def searchable_fields() -> list[str]:
    """The fields a space file may name."""
    from server.schema.paths import iter_fields

    out = []
    for m in iter_fields():
        if split_path(m.path)[0] in TUNABLE_SECTIONS and m.range is not None and not m.choices:
            if not m.per_joint or m.path == "controller.K":
                out.append(m.path)
    return out


def load_space_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """A space file: a mapping of field path -> ``[lo, hi]``, ``{lo, hi, log}`` or ``fixed`` (see :func:`build_space`)."""
    from server.schema.yaml_io import parse_yaml

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise TuneError(f"--space {path}: cannot read it: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise TuneError(f"--space {path}: not UTF-8 text") from None
    try:
        data = parse_yaml(text, str(path))
    except PresetError as e:
        raise TuneError(f"--space {e}") from None
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise TuneError(f"--space {path}: expected a mapping of field -> [lo, hi] | {{lo, hi, log}} | fixed")
    return dict(data)


def settings_of(space: Sequence[Dim], params: Mapping[str, Any], preset: Preset) -> dict[str, Any]:
    """The preset fields a trial's optuna parameters set (h in seconds, K per joint)."""
    dt = float(preset.simulation.dt)
    out: dict[str, Any] = {}
    for d in space:
        v = params[d.name]
        if d.kind == "steps":
            out[d.path] = round(int(v) * dt, 12)
        elif d.kind == "scale":
            out[d.path] = [float(v) * float(k) for k in read_path(preset, d.path)]
        else:
            out[d.path] = float(v)
    return out
