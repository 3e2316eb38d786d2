"""ui._viser_cast: viser's property casting from a table gives what viser's own method gives."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
import viser
from viser._assignable_props_api import AssignablePropsBase

from ui import _viser_cast

CASES: list[tuple[Any, Any, str]] = [
    (npt.NDArray[np.float32], [[1.0, 2.0, 3.0]], "batched_positions"),
    (npt.NDArray[np.float32], np.arange(6, dtype=np.float64).reshape(2, 3), "points"),
    (npt.NDArray[np.float16], np.ones(3), "x"),
    (npt.NDArray[np.float64], np.ones(3, dtype=np.float32), "x"),
    (npt.NDArray[np.uint8], np.array([0.5, 1.0, 0.0]), "color"),
    (npt.NDArray[np.uint8], np.array([300, -4, 7]), "batched_colors"),
    (npt.NDArray[np.uint8], np.array([1, 2], dtype=np.uint8), "data"),
    (tuple[float, ...], (1, 2.5), "position"),
    (tuple[npt.NDArray[np.float32], ...], (np.ones(2), np.zeros(3)), "uplot_data"),
    (tuple[float, float, float], (1.0, 2.0, 3.0), "wxyz"),
    (str, "**t = 1.00 s**", "content"),
    (int | None, None, "order"),
]


class _Viser:
    """Recurses into viser's own method (installed or not)."""

    _cast_value_recursive = _viser_cast.viser_cast


@pytest.mark.parametrize(("hint", "value", "name"), CASES)
def test_cast_equals_vipers(hint: Any, value: Any, name: str) -> None:
    want = _Viser()._cast_value_recursive(hint, value, name)
    for _ in range(2):  # the second from the table
        got = _viser_cast._cast(None, hint, value, name)  # type: ignore[arg-type]
        assert type(got) is type(want)
        if isinstance(want, np.ndarray):
            assert got.dtype == want.dtype and np.array_equal(got, want)
        elif isinstance(want, tuple):
            assert len(got) == len(want)
            for g, w in zip(got, want):
                assert type(g) is type(w) and np.array_equal(g, w)
                assert getattr(g, "dtype", None) == getattr(w, "dtype", None)
        else:
            assert got == want


def test_installed_by_the_dashboard_and_a_handle_still_casts() -> None:
    import ui.dashboard  # noqa: F401  (installs it)

    assert AssignablePropsBase._cast_value_recursive is _viser_cast._cast
    _viser_cast.install()  # idempotent
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        h = server.scene.add_batched_axes("/b", batched_wxyzs=np.tile([1.0, 0, 0, 0], (2, 1)), batched_positions=np.zeros((2, 3)))
        h.batched_positions = [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]
        assert h.batched_positions.dtype == np.float32 and h.batched_positions[1, 2] == 6.0
    finally:
        server.stop()


def test_not_installed_over_another_replacement(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(AssignablePropsBase, "_cast_value_recursive", lambda self, h, v, n: v)
    with pytest.raises(RuntimeError, match="replaced by someone else"):
        _viser_cast.install()
