"""`petc bounds`: the paper's bounds beside what a run measured."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from controller import law
from server.engine.simulation import simulate
from server.schema import load_preset
from server.studies.bounds import measured_from_record, saturation_floor, theory_for_run

JSON_KEYS = (
    "model_path",
    "samples",
    "m_lo",
    "m_hi",
    "c_bar",
    "g_bar",
    "eps_bar",
    "a",
    "l_1",
    "l_M",
    "nu_s",
    "h_star_s",
    "measured",
)


@pytest.fixture(scope="module")
def paper_run():
    preset = load_preset("iiwa14_paper")
    return preset, simulate(preset, duration=0.5)


def test_measured_figures_are_the_runs_own(paper_run):
    preset, res = paper_run
    a = res.record.view()
    m = measured_from_record(a, preset.to_params())
    assert m.iet_min_s == pytest.approx(res.metrics["iet_min_s"])
    assert m.max_xi_over_omega == pytest.approx(res.metrics["max_xi_over_omega"])
    assert m.events == res.metrics["events"] and m.h_s == preset.trigger.h
    xi = a["xi"]
    t = a["t"][a["mon_idx"]]
    assert m.max_dxi == pytest.approx(np.max(np.linalg.norm(np.diff(xi, axis=0), axis=1) / np.diff(t)))


def test_r_is_the_smallest_saturation_ratio_recomputed_from_the_law(paper_run):
    preset, res = paper_run
    a = res.record.view()
    p = preset.to_params()
    r = saturation_floor(a, p)
    assert 0 < r < 1  # the iiwa saturates in its first 0.2 s
    # By hand at every instant (slow but plain): min over joints of u_c / tau_c.
    q, dq, qr, dqr, t = a["q"], a["dq"], a["q_ref"], a["dq_ref"], a["t"]
    lows = []
    for l, k in enumerate(a["mon_idx"][:2000]):
        err = law.filtered_error(p.law, t[k], q[k], dq[k], qr[k], dqr[k], q[0] - qr[0], dq[0] - dqr[0])
        tau, _ = law.barrier_torque(p.law, err, a["chi"][l])
        ratio = np.divide(a["u_c"][l], tau, out=np.ones_like(tau), where=tau != 0)
        lows.append(np.min(ratio))
    assert r == pytest.approx(min(lows))


def test_no_saturation_gives_r_one():
    preset = load_preset("fr3_paper_h1")
    res = simulate(preset, duration=0.5)
    a = res.record.view()
    lim = preset.to_params().limits
    assert not np.any((a["u_c"] <= lim.u_lo) | (a["u_c"] >= lim.u_hi))  # no joint at a limit
    assert saturation_floor(a, preset.to_params()) == 1.0


def test_bounds_use_the_run_implied_r_and_a0_and_are_conservative(paper_run):
    preset, res = paper_run
    b = theory_for_run(preset, res.record.view(), samples=2000)
    for k in JSON_KEYS:
        assert k in b, k
    m = b["measured"]
    assert b["samples"] == 2000
    assert m["max_xi_over_omega"] < b["a"] < 1  # Remark rm2 holds on this run, and a < 1
    assert m["max_dxi"] < b["l_1"]
    assert any("not a guaranteed bound" in n for n in b["notes"])
    # h* from eq:petc_MXIET with the composed a and l_1.
    assert b["h_star_s"] == pytest.approx((1 - b["a"]) * preset.controller.omega / b["l_1"])
    assert b["h_below_h_star"] is (preset.trigger.h < b["h_star_s"])


def test_fr3_bounds_see_only_the_payloads_gravity():
    preset = load_preset("fr3_paper_h1_payload")
    res = simulate(preset, duration=0.3)
    b = theory_for_run(preset, res.record.view(), samples=1000)
    assert 0 < b["g_bar_seen"] < b["g_bar"]
    no_payload = theory_for_run(
        load_preset("fr3_paper_h1"), simulate(load_preset("fr3_paper_h1"), duration=0.3).record.view(), samples=1000
    )
    assert no_payload["g_bar_seen"] == pytest.approx(0.0, abs=1e-9)


def test_petc_bounds_json_has_the_issue_keys():
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "server.cli",
            "bounds",
            "--preset",
            "iiwa14_hold",
            "--duration",
            "0.2",
            "--samples",
            "500",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    b = json.loads(r.stdout)
    for k in JSON_KEYS:
        assert k in b, k
    assert b["samples"] == 500 and b["model_path"].endswith("iiwa14_authors.xml")
    for k in ("iet_min_s", "max_xi_over_omega", "max_dxi", "r", "h_s"):
        assert k in b["measured"], k


def test_petc_bounds_table_and_bad_flags():
    r = subprocess.run(
        [sys.executable, "-m", "server.cli", "bounds", "--preset", "iiwa14_hold", "--duration", "0.2", "--samples", "500"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    for s in ("m_lo", "eps_bar", "Remark rm2", "eq:petc_MIET", "eq:petc_MXIET", "not a guaranteed bound"):
        assert s in r.stdout, s
    bad = subprocess.run(
        [sys.executable, "-m", "server.cli", "bounds", "--preset", "iiwa14_hold", "--samples", "5"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and "--samples" in bad.stderr and "100-1000000" in bad.stderr


def test_the_theory_refuses_a_run_of_a_comparison_controller():
    from server.studies.bounds import TheoryNotApplicable

    preset = load_preset("iiwa14_wang2022")
    res = simulate(preset, duration=0.02)
    with pytest.raises(TheoryNotApplicable, match="re-implemented"):
        theory_for_run(preset, res.record.view(), samples=200)
