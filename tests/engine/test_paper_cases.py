"""The paper's scenarios, full length, with the paper's parameters: what the core must show.

The bounds are the acceptance criteria of the core (the paper's own figures
are printed beside ours by ``petc simulate``; docs/paper-map.md §7 explains why
transmission differs): no q-limit violation, no limit violation or barrier
breach after the start-up transient, MIET >= h, steady-state RMSE within a
small multiple of the paper's.
"""

from __future__ import annotations

import numpy as np
import pytest

from server.engine.simulation import simulate
from server.schema import load_preset


@pytest.fixture(scope="module")
def iiwa():
    return simulate(load_preset("iiwa14_paper"))


def test_iiwa14_paper_case(iiwa):
    m = iiwa.metrics
    p = iiwa.preset
    assert m["sim_s"] == pytest.approx(10.0)
    assert m["violations"]["q"] == 0
    for kind in ("dq", "u"):
        last = m["violation_times"][kind]["last_s"]
        assert last is None or last < 0.5, (kind, last)
    last_breach = m["barrier_breach_times"]["last_s"]
    assert last_breach is None or last_breach < 0.5
    assert m["iet_min_s"] >= p.trigger.h - 1e-12
    assert max(m["rmse_q_deg"]) <= 0.1
    assert m["transmission_pct"] <= 35.0
    assert m["actuator_clips"] == 0


def test_iiwa14_tracks_the_tricuspid_after_T(iiwa):
    rec = iiwa.record.view()
    after = rec["t"] >= iiwa.preset.controller.T
    e = np.abs(rec["q"][after] - rec["q_ref"][after])
    assert np.degrees(e.max()) < 0.2


@pytest.mark.parametrize("name", ["fr3_paper_h1", "fr3_paper_h2", "fr3_paper_h1_payload", "fr3_paper_h2_payload"])
def test_fr3_paper_cases(name):
    res = simulate(load_preset(name))
    m, p = res.metrics, res.preset
    assert m["violations"]["q"] == 0
    assert m["barrier_breaches"] == 0
    assert m["iet_min_s"] >= p.trigger.h - 1e-12
    assert max(m["rmse_q_deg"]) <= 0.3
    assert 0 < m["transmission_pct"] <= 100.0 / round(p.trigger.h / p.simulation.dt)
