"""The comparison controllers in presets and runs: schema sections and the factory.

A preset with a ``baseline`` section (``kind: wang2022`` or ``kind: chen2023``)
is run with that controller instead of the paper's law, on the same plant,
reference, disturbance, limits, base period and saturation, so that the
comparison differs in the controller only. The section lists every constant of the controller's
parameter dataclass (``controller.baselines.*``) except those the preset
already fixes elsewhere: the torque limits (``limits.u_lo/u_hi``), the base
period (``simulation.dt``) and the prescribed time (``controller.T``, the same
T for every method). The defaults are the module's ``default_params``:
the paper's comparison values mapped onto each controller's constants, and
our documented choices where the paper gives none (each module's docstring
in ``controller/baselines/`` says which is which).

Both controllers are re-implementations with a reconstructed structure; their
``LABEL`` says so, and every table, figure and GUI label uses it.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictInt, StrictStr, create_model

from controller.baselines import chen2023, wang2022
from controller.params import field_range
from server.schema.fields import constraints

__all__ = ["COMPARISONS", "BaselineSection", "baseline_params", "label_of"]

COMPARISONS = {"wang2022": wang2022, "chen2023": chen2023}
"""kind -> module (``default_params``, ``initial_state``, ``step``, ``LABEL``)."""

# Fixed by other sections of the preset, or derived from its reference.
_FROM_PRESET = {"u_lo", "u_hi", "dt", "T", "T_s", "q_d_sup", "centres", "k_b2"}
_DOCS = {
    "wang2022": "controller/baselines/wang2022.py",
    "chen2023": "controller/baselines/chen2023.py",
}


_ATTR = re.compile(r"^\s{4,}([a-zA-Z_][\w, ]*):\s*(.*)$")


def _attribute_docs(cls: type) -> dict[str, tuple[str, str]]:
    """name -> (unit, description) from a dataclass docstring's ``Attributes:`` lines
    (``c1, c2: [1/s], [N m s/rad] Backstepping gains ...``)."""
    out: dict[str, tuple[str, str]] = {}
    for line in (cls.__doc__ or "").splitlines():
        m = _ATTR.match(line)
        if not m:
            continue
        names = [x.strip() for x in m.group(1).split(",") if x.strip()]
        rest = m.group(2)
        lead = re.match(r"^((?:\[[^\]]*\],?\s*)+)", rest)
        units = re.findall(r"\[([^\]]*)\]", lead.group(1)) if lead else []
        if len(units) < len(names):
            units = (units[:1] or ["-"]) * len(names)
        text = re.sub(r"^(\[[^\]]*\],?\s*)+", "", rest).strip()
        for name, unit in zip(names, units):
            out[name] = (unit or "-", text)
    return out


_Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]


def _section(kind: str) -> type[BaseModel]:
    mod = COMPARISONS[kind]
    # The defaults for a 7-joint arm; per-joint fields are given per joint.
    ref = mod.default_params(7, -100.0, 100.0, 1e-4, 4.0)
    fields: dict[str, Any] = {
        "kind": (Literal[kind], Field(description=f"{mod.LABEL} ({_DOCS[kind]})")),  # type: ignore[valid-type] (built per kind)
    }
    docs = _attribute_docs(type(ref))
    for f in dataclasses.fields(ref):
        if f.name in _FROM_PRESET:
            continue
        v = getattr(ref, f.name)
        rng = field_range(type(ref), f.name)
        unit, text = docs.get(f.name, ("-", ""))
        bounds: dict[str, float] = {}
        if rng is not None:  # the dataclass declares its range: the schema enforces it too
            unit, text = rng.unit or "-", rng.doc or text
            bounds = constraints(rng)
            allowed = rng.describe()
        else:
            allowed = f"checked by {type(ref).__name__} (controller/baselines/{kind}.py)"
        desc = f"{text or f.name} ({mod.LABEL}; {_DOCS[kind]})"
        extra = {"unit": unit, "range": allowed}
        # Strict types, as every field of a preset: a number is a number, not "0.5" or true.
        if isinstance(v, np.ndarray):
            fields[f.name] = (
                tuple[_Finite, ...] | None,
                Field(None, description=desc + "; per joint; null: the default", json_schema_extra=extra),
            )
        elif isinstance(v, bool):
            fields[f.name] = (StrictBool, Field(v, description=desc))
        elif isinstance(v, str):
            fields[f.name] = (StrictStr, Field(v, description=desc))
        elif v is None or isinstance(v, int):
            fields[f.name] = (StrictInt | None, Field(v, description=desc, json_schema_extra=extra))
        else:
            fields[f.name] = (_Finite, Field(float(v), description=desc, json_schema_extra=extra, **bounds))
    model = create_model(
        f"{kind.capitalize()}Section",
        __config__=ConfigDict(extra="forbid", frozen=True),
        __doc__=f"The constants of {mod.LABEL}; validated by its dataclass when the preset is checked.",
        **fields,
    )
    return model


Wang2022Section = _section("wang2022")
Chen2023Section = _section("chen2023")

BaselineSection = Annotated[
    Wang2022Section | Chen2023Section,  # type: ignore[valid-type]
    Field(discriminator="kind", description="run a comparison controller instead of the paper's law (re-implemented)"),
]


def label_of(preset: Any) -> str:
    """The controller's label: the paper's law, or a baseline's "re-implemented" label."""
    b = getattr(preset, "baseline", None)
    return "proposed (the paper's law)" if b is None else COMPARISONS[b.kind].LABEL


def baseline_params(preset: Any, q_ref: np.ndarray | None = None) -> tuple[Any, Any]:
    """(module, parameters) of a preset's baseline.

    Args:
        preset: A preset with a ``baseline`` section.
        q_ref: [rad] The sampled reference (N, n), for chen2023's sup |q_d,i|;
            None: zeros (validation only).

    Raises:
        ValueError: a constant outside its allowed range (the dataclass's message).
    """
    b = preset.baseline
    mod = COMPARISONS[b.kind]
    n = preset.n
    values = {k: v for k, v in b.model_dump().items() if k != "kind" and v is not None}
    for k, v in list(values.items()):
        if isinstance(v, (list, tuple)):
            if len(v) != n:
                raise ValueError(f"baseline.{k} has {len(v)} values; {preset.plant.model} has {n} joints")
            values[k] = np.asarray(v, dtype=float)
    if b.kind == "chen2023" and q_ref is not None:
        values["q_d_sup"] = np.max(np.abs(np.asarray(q_ref)), axis=0)
    lim = preset.limits
    params = mod.default_params(
        n,
        np.asarray(lim.u_lo, dtype=float),
        np.asarray(lim.u_hi, dtype=float),
        preset.simulation.dt,
        preset.controller.T,
        **values,
    )
    return mod, params
