"""The trigger test the dashboard plots and the one the telemetry sends are ``controller.trigger``'s.

On a recorded run of ``iiwa14_paper`` (with a retune of alpha and beta0
half-way), both sides of eq:petc_mechanism, ||u_c - u|| and
alpha ||u|| + beta(t), are rebuilt by :mod:`controller.trigger`; the
telemetry's rows (``server.live.telemetry.trigger_rows``) and the chart's
cache (``ui._plots.LivePlots``) must equal them, and must get them by calling
it (a copy of the formula elsewhere fails here).
"""

from __future__ import annotations

import numpy as np
import pytest
import viser

from controller import trigger as ct
from server.engine.simulation import Simulation
from server.live import telemetry as tm
from server.schema import load_preset
from ui import _plots

N_STEPS = 3000  # 0.3 s at dt = 0.1 ms: 1500 monitoring instants (h = 0.2 ms)


class _Snap:
    """What LivePlots reads of a snapshot, from an offline run."""

    def __init__(self, sim: Simulation) -> None:
        self.record, self.n_samples, self.n_monitor = sim.record, sim.record.n_samples, sim.record.n_monitor


@pytest.fixture(scope="module")
def recorded():
    """A short iiwa14_paper run, retuned (alpha, beta0) half-way: (record, T)."""
    preset = load_preset("iiwa14_paper")
    sim = Simulation(preset, duration=N_STEPS * preset.simulation.dt)
    sim.advance(N_STEPS // 2)
    sim.retune(load_preset("iiwa14_paper", ["trigger.alpha=0.3", "trigger.beta0=0.5"]))
    sim.advance(N_STEPS - N_STEPS // 2)
    return sim, float(preset.controller.T)


@pytest.fixture(scope="module")
def expected(recorded):
    """Both sides of the trigger test at every monitoring instant, from controller.trigger alone."""
    sim, T = recorded
    rec = sim.record
    a, rows = rec.view(), np.arange(rec.n_monitor)
    alpha, beta0 = rec.in_force(rows, "trigger", "alpha"), rec.in_force(rows, "trigger", "beta0")
    u = ct.held_input(a["u_c"], a["event"], np.zeros(a["u_c"].shape[1]))
    t = a["t"][a["mon_idx"]]
    gap, thr = ct.gap_and_threshold(a["u_c"], u, t, alpha=alpha, beta0=beta0, T=T)
    return dict(t=t, u=u, gap=gap, threshold=thr, alpha=alpha, beta0=beta0, event=a["event"])


def test_controller_trigger_gives_the_loops_events(recorded, expected):
    sim, T = recorded
    ev, alpha, beta0 = expected["event"], expected["alpha"], expected["beta0"]
    assert len(np.unique(alpha)) == 2 and len(np.unique(beta0)) == 2  # the retune is in the rows
    assert 0 < ev[1:].sum() < ev.size - 1  # both decisions happen
    np.testing.assert_array_equal(expected["gap"][1:] >= expected["threshold"][1:], ev[1:])
    # The held input is what the loop applied just before each instant.
    a = sim.record.view()
    np.testing.assert_array_equal(expected["u"][1:], a["u"][a["mon_idx"][1:] - 1])
    # The array form agrees with the one-instant rule the loop uses.
    for j in (1, 7, ev.size // 2, ev.size - 1):
        trig = load_preset("iiwa14_paper", [f"trigger.alpha={float(alpha[j])!r}", f"trigger.beta0={float(beta0[j])!r}"]).trigger
        u_c, u, t = a["u_c"][j], expected["u"][j], float(expected["t"][j])
        assert expected["threshold"][j] == pytest.approx(ct.threshold(trig, T, t, u), rel=1e-12)
        assert ct.is_event(trig, T, t, u_c, u, first=False) == bool(ev[j])


def _spy(monkeypatch, module) -> list[int]:
    calls: list[int] = []
    real = ct.gap_and_threshold

    def spy(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(module, "gap_and_threshold", spy)
    return calls


def test_the_telemetrys_trigger_test_is_controller_triggers(recorded, expected, monkeypatch):
    sim, T = recorded
    a = sim.record.view()
    calls = _spy(monkeypatch, tm.rows)
    n = a["u_c"].shape[1]
    tr = tm.trigger_rows(
        expected["t"], a["u_c"], a["event"], tm.TriggerCarry.initial(n), alpha=expected["alpha"], beta0=expected["beta0"], T=T
    )
    assert calls
    np.testing.assert_array_equal(tr.gap, expected["gap"])
    np.testing.assert_array_equal(tr.threshold, expected["threshold"])


def test_the_dashboards_plotted_trigger_test_is_controller_triggers(recorded, expected, monkeypatch):
    sim, _ = recorded
    calls = _spy(monkeypatch, _plots)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        plots = _plots.LivePlots(server.gui, window_s=0.5, max_points=100)
        plots.update(_Snap(sim))
        c, nm = plots._cache, sim.record.n_monitor
        assert calls
        np.testing.assert_array_equal(c.lhs[:nm], expected["gap"])
        np.testing.assert_array_equal(c.rhs[:nm], expected["threshold"])
    finally:
        server.stop()
