"""viser's property casting without building ``typing`` aliases on every assignment.

Every property write of a viser handle (a markdown's ``content``, a plot's
data, a scene node's pose) goes through
``AssignablePropsBase._cast_value_recursive``, which compares the property's
type hint with ``npt.NDArray[np.float16]``, ``[np.float32]``,
``[np.float64]`` and ``[np.uint8]``, subscripting ``typing`` afresh each
time: about a quarter of a dashboard frame's CPU (``docs/classroom.md``).
:func:`install` replaces it with the same casts, the hint's kind looked up in
a table built once per hint. The results are those of viser's own method
(``tests/ui/test_viser_cast.py`` compares the two); viser is pinned
(``viser>=1.1,<1.2``), and the replacement is installed only over the method
it was written against.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from viser._assignable_props_api import AssignablePropsBase, colors_to_uint8

__all__ = ["install", "viser_cast"]

viser_cast = AssignablePropsBase._cast_value_recursive
"""viser's own method (kept: the test compares with it, and a hint this module cannot key falls back to it)."""

_ARRAYS = {
    npt.NDArray[np.float16]: np.float16,
    npt.NDArray[np.float32]: np.float32,
    npt.NDArray[np.float64]: np.float64,
}
_U8 = npt.NDArray[np.uint8]
_KINDS: dict[Any, tuple[str, Any]] = {}  # hint -> ("array", dtype) | ("u8", None) | ("tuple", element hint) | ("plain", None)


def _kind(hint: Any) -> tuple[str, Any]:
    """What viser's cast does with a value of this hint (the order of its tests)."""
    for h, dtype in _ARRAYS.items():
        if hint == h:
            return "array", dtype
    if hint == _U8:
        return "u8", None
    args = getattr(hint, "__args__", None)
    if getattr(hint, "__origin__", None) is tuple and args is not None and len(args) == 2 and args[1] is ...:
        return "tuple", args[0]
    return "plain", None


def _cast(self: AssignablePropsBase[Any], hint: Any, value: Any, prop_name: str) -> Any:
    """``AssignablePropsBase._cast_value_recursive``, with the hint's kind from a table."""
    try:
        kind, arg = _KINDS[hint]
    except KeyError:
        kind, arg = _KINDS[hint] = _kind(hint)
    except TypeError:  # an unhashable hint: viser's own way
        return viser_cast(self, hint, value, prop_name)
    if kind == "array":
        return np.asarray(value).astype(arg)
    if kind == "u8" and "color" in prop_name:
        return colors_to_uint8(value)
    if isinstance(value, np.ndarray):
        return value
    if kind == "tuple" and isinstance(value, tuple):
        return tuple(_cast(self, arg, item, prop_name) for item in value)
    return value


def install() -> None:
    """Put :func:`_cast` in place of viser's method (idempotent; only over the method it replaces)."""
    current = AssignablePropsBase._cast_value_recursive
    if current is _cast:
        return
    if current is not viser_cast:
        raise RuntimeError("viser's _cast_value_recursive was replaced by someone else: not patched")
    AssignablePropsBase._cast_value_recursive = _cast  # type: ignore[method-assign]
