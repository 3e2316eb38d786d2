"""``RunningMetrics`` (the live session's metrics, fed as the run grows) equals ``summarize`` of the same rows;
with the health verdict it reads one ``RunScan`` of the run."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.metrics import RunningMetrics, summarize
from controller.scan import RunScan
from server.engine.health import HealthMonitor, health
from server.engine.record import MONITOR_ARRAYS
from server.engine.simulation import Simulation
from server.schema import load_preset


def _same(a, b, path="") -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and math.isnan(a):
        assert isinstance(b, float) and math.isnan(b), path
    elif isinstance(a, float):
        assert b == pytest.approx(a, rel=1e-12, abs=1e-15), path
    else:
        assert a == b, path


def _cut(view: dict[str, np.ndarray], k: int) -> tuple[dict[str, np.ndarray], int]:
    """The record as it stood after sample k: the samples below k and the monitoring rows at them."""
    j = int(np.searchsorted(view["mon_idx"], k))
    return {n: a[:j] if n in MONITOR_ARRAYS else a[:k] for n, a in view.items()}, j


class _Run:
    def __init__(self, sim: Simulation) -> None:
        self.params0, self.retunes = sim.params0, sim.retunes
        view = {k: a.copy() for k, a in sim.record.view().items()}
        # Faults planted before and after each retune and T (= 4 s): q, dq, u beyond limits, xi beyond omega.
        for k in (700, 1800, 3000, 4200, 5200, 5900):
            view["q_true"][k, 2] = 3.0
            view["dq_true"][k + 1, 4] = -1.0
            view["u"][k + 2, 1] = 7.0
        mon = view["mon_idx"]
        for k in (900, 2600, 4700):
            j = int(np.searchsorted(mon, k))
            view["xi"][j] = 10.0
            view["u_c"][j, 3] = 100.0
        self.view = view


@pytest.fixture(scope="module")
def retuned_run():
    """fr3 at h = 2 ms with sensor noise, retuned twice (tighter dq and u limits, then a small omega), with
    violations, saturation and barrier breaches planted before and after T, under three parameter sets."""
    base = ["simulation.duration=6", "trigger.h=0.002", "simulation.noise.q_std=0.0002", "simulation.noise.dq_std=0.002"]
    sim = Simulation(load_preset("fr3_paper_h1", base))
    for t_s, extra in (
        (1.5, ["limits.dq_hi=[0.3,0.3,0.3,0.3,0.3,0.3,0.3]", "limits.u_hi=[3,3,3,3,3,3,3]"]),
        (4.5, ["limits.dq_hi=[0.3,0.3,0.3,0.3,0.3,0.3,0.3]", "limits.u_hi=[3,3,3,3,3,3,3]", "controller.omega=0.05"]),
    ):
        sim.advance(sim.steps_to_instant(int(t_s / sim.dt) - sim.k))
        sim.retune(load_preset("fr3_paper_h1", base + extra))
    sim.advance(sim.n_samples)
    return _Run(sim)


def test_fed_in_pieces_equals_the_whole(retuned_run) -> None:
    sim = retuned_run
    view = sim.view
    whole = summarize(view, sim.params0, changes=sim.retunes)
    assert whole["violations"]["dq"] > 0 and whole["saturated_instants"]["count"] > 0 and whole["barrier_breaches"] > 0
    assert whole["events_transient"] > 0 and whole["events_steady"] > 0 and "rmse_q_deg_true" in whole
    rng = np.random.default_rng(3)
    cuts = sorted({1, 2, 3, 1499, 1500, 1501, 4000, *rng.integers(1, view["t"].size, 25).tolist(), view["t"].size})
    running = RunningMetrics(sim.params0)
    for k in cuts:
        part, j = _cut(view, k)
        changes = [(jj, p) for jj, p in sim.retunes if jj <= j]
        _same(summarize(part, sim.params0, changes=changes), running.feed(part, changes).result(), f"@{k}")
    _same(whole, running.result())


def test_a_retune_dated_into_rows_already_read_starts_over(retuned_run) -> None:
    sim = retuned_run
    view = sim.view
    part, j = _cut(view, 5000)
    running = RunningMetrics(sim.params0).feed(part)  # read with the first parameters only
    changes = [(jj, p) for jj, p in sim.retunes if jj <= j]  # the retune at 1.5 s reaches into rows read
    _same(summarize(part, sim.params0, changes=changes), running.feed(part, changes).result())
    _same(summarize(view, sim.params0, changes=sim.retunes), running.feed(view, sim.retunes).result())


def test_another_shorter_record_starts_over(retuned_run) -> None:
    sim = retuned_run
    view = sim.view
    running = RunningMetrics(sim.params0).feed(view, sim.retunes)
    part, _ = _cut(view, 800)  # a new run's record (fewer rows): not the one fed so far
    _same(summarize(part, sim.params0), running.feed(part).result())


def test_nothing_fed_is_an_error() -> None:
    sim = Simulation(load_preset("fr3_paper_h1", ["simulation.duration=0.1"]))  # its parameters only
    with pytest.raises(ValueError, match="nothing fed"):
        RunningMetrics(sim.params0).result()


def test_violations_after_T_and_the_control_effort() -> None:
    """``violations_steady`` counts only the samples at t >= T out of the limits; ``u_energy`` is sum ||u||^2 dt."""
    sim = Simulation(load_preset("fr3_paper_h1", ["simulation.duration=6", "simulation.noise.q_std=0.0001"]))
    sim.advance(sim.n_samples)
    view = {k: a.copy() for k, a in sim.record.view().items()}
    for k in (700, 3000, 3999):  # before T = 4 s (k = 4000 at 1 ms)
        view["q_true"][k, 2] = 3.0
    for k in (4000, 4500, 5900):
        view["q_true"][k, 0] = -3.0
        view["dq_true"][k + 1, 4] = -1.0
    view["u"][5000, 1] = 7.0
    m = summarize(view, sim.params0)
    lim = sim.params0.limits
    steady = view["t"] >= 4.0 - 0.5e-3
    q_bad = np.any((view["q_true"] < lim.q_lo) | (view["q_true"] > lim.q_hi), axis=1)
    assert m["violations"]["q"] == int(q_bad.sum()) >= 6
    assert m["violations_steady"] == {"q": int((q_bad & steady).sum()), "dq": 3, "u": 1}
    assert m["violations_steady"]["q"] >= 3 and m["violations_steady"]["q"] < m["violations"]["q"]
    assert m["u_energy"] == pytest.approx(float(np.sum(view["u"] ** 2)) * 1e-3, rel=1e-12)
    assert m["u_energy"] > summarize(sim.record.view(), sim.params0)["u_energy"]  # the planted 7 N m adds


def test_one_scan_read_by_the_metrics_and_the_verdict_equals_each_alone(retuned_run) -> None:
    """The live session's read side: one pass over each new row, read by both (``controller.scan``)."""
    sim = retuned_run
    view = sim.view
    scan, running, monitor = RunScan(sim.params0), RunningMetrics(sim.params0), HealthMonitor(sim.params0)
    k_read = j_read = 0
    for k in (1, 1499, 1500, 1501, 3333, 5000, view["t"].size):
        part, j = _cut(view, k)
        changes = [(jj, p) for jj, p in sim.retunes if jj <= j]
        new = scan.feed(part, changes)
        assert (new.n_samples, new.n_monitor) == (k, j) and not new.restarted
        # Only the new rows, each once.
        assert sum(sp.k1 - sp.k0 for sp in new.spans) == k - k_read and sum(sp.j1 - sp.j0 for sp in new.spans) == j - j_read
        k_read, j_read = k, j
        monitor.changes = changes
        running.take(part, new)
        monitor.take(part, new)
        _same(summarize(part, sim.params0, changes=changes), running.result(), f"@{k}")
        assert monitor.verdict() == health(part, sim.params0, changes=changes), f"@{k}"
    assert scan.feed(view, sim.retunes).spans == ()  # nothing new: nothing read


def test_a_scan_splits_the_rows_at_each_retune(retuned_run) -> None:
    sim = retuned_run
    new = RunScan(sim.params0).feed(sim.view, sim.retunes)
    assert [sp.params for sp in new.spans] == [sim.params0, *(p for _, p in sim.retunes)]
    mon = sim.view["mon_idx"]
    for sp, (j, _) in zip(new.spans[1:], sim.retunes):
        assert sp.j0 == j and sp.k0 == mon[j]  # a set starts at its first monitoring row's sample
    assert new.spans[-1].k1 == sim.view["t"].size and new.spans[-1].j1 == mon.size
    # The tighter dq limit of the first retune finds what the first set's limits let pass.
    assert any(sp.outside["dq"].any() for sp in new.spans[1:])
