"""petc reproduce: the claim logic on synthetic metrics, the paper comparison, and --quick end to end."""

from __future__ import annotations

import csv
import math
import re
import subprocess
import sys

import numpy as np
import pytest

from server.schema import PresetError, load_preset
from server.studies import reproduce as R

N = 7
H, DT = 2e-4, 1e-4


def metrics(tx=5.0, rq=0.01, rdq=0.1, viol=(0, 0, 0), miet=H, samples=50_000) -> dict:
    """A metrics dict with the keys of controller.metrics.summarize that the reproduction reads."""
    rq = [rq] * N if np.isscalar(rq) else list(rq)
    rdq = [rdq] * N if np.isscalar(rdq) else list(rdq)
    return {
        "transmission_pct": tx,
        "events": int(tx * samples / 100),
        "samples": samples,
        "iet_min_s": miet,
        "iet_mean_s": 0.0016,
        "iet_max_s": 0.0098,
        "rmse_q_deg": rq,
        "rmse_dq_deg_s": rdq,
        "violations": {"q": viol[0], "dq": viol[1], "u": viol[2]},
        "violation_times": {
            k: {"count": n, "first_s": 0.1 if n else None, "last_s": 0.2 if n else None} for k, n in zip(("q", "dq", "u"), viol)
        },
        "barrier_breaches": 0,
        "engine": "compiled",
    }


def case(method, m, *, family="iiwa", role=None, status="ok", h=H, dt=DT, paper=None) -> R.Case:
    role = role or ("proposed" if method == "proposed" or family == "fr3" else "baseline")
    return R.Case(
        method=method,
        preset=f"p_{method}",
        family=family,
        role=role,
        label=method,
        status=status,
        metrics=m if status == "ok" else None,
        h_s=h,
        dt_s=dt,
        T_s=4.0,
        duration_s=10.0,
        paper=paper,
    )


def good_cases() -> list[R.Case]:
    return [
        case("proposed", metrics(tx=6.0, rq=0.01, rdq=0.1)),
        case("chen2023", metrics(tx=30.0, rq=1.0, rdq=5.0, miet=3e-4)),
        case("wang2022", metrics(tx=56.0, rq=2.0, rdq=9.0, miet=1e-4)),
        case("fr3_paper_h1", metrics(tx=80.0, miet=1e-3), family="fr3", h=1e-3, dt=1e-3),
    ]


def verdicts(cases) -> list[str]:
    return [c.verdict for c in R.check_claims(cases)]


# --- the claims on synthetic metrics --------------------------------------------------------------


def test_every_claim_true():
    claims = R.check_claims(good_cases())
    assert [c.number for c in claims] == [1, 2, 3, 4]
    assert [c.verdict for c in claims] == ["true"] * 4
    assert all(not c.why for c in claims)
    text = "\n".join(claims[0].lines)
    assert "per joint" in text and "overall (RMS over the joints)" in text and "position" in text and "velocity" in text


def test_claim1_false_on_one_joint_only_though_lower_overall():
    cs = good_cases()
    rq = [1.0] * N
    rq[3] = 0.005  # chen2023 beats the proposed 0.01 deg on joint 4 alone
    cs[1].metrics = metrics(tx=30.0, rq=rq, rdq=5.0)
    c1 = R.check_claims(cs)[0]
    assert c1.verdict == "false"
    assert "j4" in c1.why and "chen2023" in c1.why
    lines = {ln.split(":")[0]: ln for ln in c1.lines}
    assert lines["against chen2023, position per joint [deg]"].endswith("false")
    assert lines["against chen2023, position overall (RMS over the joints) [deg]"].endswith("true")
    assert verdicts(cs)[1:] == ["true"] * 3


def test_claim1_false_on_velocity_overall():
    cs = good_cases()
    cs[2].metrics = metrics(tx=56.0, rq=2.0, rdq=0.05)  # wang2022 tracks velocity better
    c1 = R.check_claims(cs)[0]
    assert c1.verdict == "false" and "velocity" in c1.why and "wang2022" in c1.why


def test_claim2_false_with_the_numbers():
    cs = good_cases()
    cs[1].metrics = metrics(tx=3.45, rq=1.0, rdq=5.0)
    c2 = R.check_claims(cs)[1]
    assert c2.verdict == "false"
    assert "3.45" in c2.why and "6.00" in c2.why
    assert verdicts(cs) == ["true", "false", "true", "true"]


def test_claim3_false_for_any_method_with_a_violation():
    for i in range(4):
        for viol in ((1, 0, 0), (0, 7, 0), (0, 0, 2)):
            cs = good_cases()
            m = dict(cs[i].metrics)
            m["violations"] = dict(zip(("q", "dq", "u"), viol))
            cs[i].metrics = m
            c3 = R.check_claims(cs)[2]
            assert c3.verdict == "false", (i, viol)
            assert cs[i].method in c3.why


def test_claim4_miet_equals_h():
    cs = good_cases()
    cs[0].metrics["iet_min_s"] = 2 * H  # never two events at consecutive instants
    c4 = R.check_claims(cs)[3]
    assert c4.verdict == "false" and "proposed" in c4.why and "MIET >= h" in c4.why
    cs = good_cases()
    cs[0].metrics["iet_min_s"] = DT  # below h: a fault of the trigger
    c4 = R.check_claims(cs)[3]
    assert c4.verdict == "false" and "< h" in c4.why and "MIET >= h" not in c4.why
    cs = good_cases()
    cs[0].metrics["iet_min_s"] = H + 1e-18  # round-off is equality
    cs[1].metrics["iet_min_s"] = 5 * H  # baselines do not count
    assert R.check_claims(cs)[3].verdict == "true"


def test_missing_baselines_leave_claims_1_2_not_checked():
    cs = good_cases()
    cs[1] = case("chen2023", None, status="not available")
    cs[2] = case("wang2022", None, status="not available")
    assert verdicts(cs) == ["not checked", "not checked", "true", "true"]
    cs[2] = case("wang2022", metrics(tx=56.0, rq=2.0, rdq=9.0))  # one baseline: checked against it
    claims = R.check_claims(cs)
    assert [c.verdict for c in claims] == ["true"] * 4
    assert any("not checked against" in ln and "p_chen2023" in ln for ln in claims[0].lines)


def test_each_claim_line_says_what_the_claim_states():
    """``petc reproduce`` prints one line per claim: its statement beside its verdict, and why when it is not true."""
    cs = good_cases()
    cs[1].metrics = metrics(tx=3.45, rq=1.0, rdq=5.0)  # claim 2 false
    lines = [c.line() for c in R.check_claims(cs)]
    assert lines[0] == f"claim 1 ({R.CLAIM_STATEMENTS[1]}): true"
    assert "steady-state RMSE" in lines[0] and "both baselines" in lines[0]
    assert lines[1].startswith(
        "claim 2 (the proposed law transmits less (lower transmission %) than both baselines): false; why: "
    )
    assert "3.45" in lines[1]
    assert "constraint violation" in lines[2] and lines[2].endswith(": true")
    assert "minimum inter-event time equals the monitoring period" in lines[3]
    assert set(R.CLAIM_STATEMENTS) == {1, 2, 3, 4}
    cs[1] = case("chen2023", None, status="not available")
    cs[2] = case("wang2022", None, status="not available")
    not_checked = R.check_claims(cs)[0]
    assert not_checked.line().startswith("claim 1 (") and ": not checked; why: no baseline run" in not_checked.line()


def test_undefined_rmse_is_not_checked():
    cs = good_cases()
    cs[0].metrics = metrics(tx=6.0, rq=math.nan, rdq=math.nan)
    assert R.check_claims(cs)[0].verdict == "not checked"


# --- ours against the paper's figures -------------------------------------------------------------


def test_differences_flag_factor_two_either_way():
    paper = {
        "transmission_pct": 6.2,
        "iet_mean_s": 0.0016,
        "iet_min_s": 0.0002,
        "iet_max_s": 0.0098,
        "rmse_q_deg": [0.004, 0.026, 0.007, 0.029, 0.002, 0.002, 0.000],
        "rmse_dq_deg_s": [0.4] * N,
    }
    m = metrics(tx=29.0, rq=[0.004, 0.04, 0.001, 0.029, 0.002, 0.002, 0.0004], rdq=[0.3] * N)
    m["iet_mean_s"], m["iet_max_s"] = 0.0012, 0.0098
    d = R.differences(case("proposed", m, paper=paper))
    text = "\n".join(d)
    assert any("transmission" in s and "larger" in s and "paper-map §7" in s for s in d)
    assert not any(s.startswith(("proposed: mean IET", "proposed: max IET")) for s in d)  # x0.75, x1: within 2
    assert "j3" in text and "j2" not in text  # 0.001 against 0.007; 0.04 against 0.026 is x1.5
    assert "j7" not in text  # 0.0004 against 0.000 (< 0.0005): consistent with the paper's rounding
    m["rmse_q_deg"][6] = 0.003
    assert "j7" in "\n".join(R.differences(case("proposed", m, paper=paper)))
    assert R.differences(case("x", m, paper=None)) == []


def test_plan_marks_an_unknown_preset_not_available(monkeypatch):
    monkeypatch.setattr(R.cases, "IIWA_CASES", (("proposed", "iiwa14_paper", None), ("nope", "no_such_preset_xyz", "wang2022")))
    monkeypatch.setattr(R.cases, "FR3_CASES", ())
    cs = R.cases._plan(quick=True)
    assert [c.status for c in cs] == ["ok", "not available"]
    assert cs[0].duration_s == R.QUICK_DURATION_S["iiwa"] and cs[0].paper["transmission_pct"] == pytest.approx(6.2)
    assert "unknown preset" in cs[1].note and "re-implemented" in cs[1].label


def test_report_and_csv_from_synthetic_cases(tmp_path):
    cs = good_cases()
    cs[2] = case("wang2022", None, status="not available")
    cs[2].note = "load_preset('iiwa14_wang2022'): unknown preset"
    files = R.write_csvs(cs, tmp_path)
    with open(files[0]) as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == R.IIWA_COLUMNS and [r[0] for r in rows[1:]] == ["proposed", "chen2023"]
    with open(files[1]) as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == R.FR3_COLUMNS and rows[1][:3] == ["fr3_paper_h1", "0.001", "0.0"]
    res = R.ReproduceResult(out=tmp_path, cases=cs, claims=R.check_claims(cs), files=files, quick=True, jobs=1, wall_s=1.0)
    text = R.write_report(res, tmp_path / "report.md").read_text()
    assert "wang2022 (wang2022): not available" in text
    for n, v in ((1, "true"), (2, "true"), (3, "true"), (4, "true")):
        assert f"**Claim {n}: {v}.**" in text


# --- end to end -----------------------------------------------------------------------------------

EXPECTED_IIWA = tuple(f"rmse_q_deg_{i}" for i in range(1, 8)) + tuple(f"rmse_dq_deg_s_{i}" for i in range(1, 8))
IIWA_HEADER = ["method", "transmission_pct", "iet_mean_s", "iet_min_s", "iet_max_s", *EXPECTED_IIWA, "violations"]
FR3_HEADER = ["method", "h_s", "payload_kg", *IIWA_HEADER[1:]]


def shipped(name: str) -> bool:
    try:
        load_preset(name)
    except PresetError as e:
        if "unknown preset" in str(e):
            return False
        raise
    return True


def test_quick_end_to_end(tmp_path):
    out = tmp_path / "tmp"
    p = subprocess.run(
        [sys.executable, "-m", "server.cli", "reproduce", "--quick", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stdout + p.stderr
    for n in (1, 2, 3, 4):  # each claim printed with what it says
        assert f"claim {n} ({R.CLAIM_STATEMENTS[n]}): " in p.stdout, p.stdout

    iiwa = [(m, n) for m, n, _ in R.IIWA_CASES if shipped(n)]
    baselines = [(m, n) for m, n, mod in R.IIWA_CASES if mod is not None]
    present = [n for _, n in iiwa] + list(R.FR3_CASES)
    assert ("iiwa14_paper" in present) and all(shipped(n) for n in R.FR3_CASES)

    expected = [
        "report.md",
        "iiwa_comparison.csv",
        "fr3_cases.csv",
        "iiwa_error_norms.png",
        "iiwa_events.png",
        "fr3_error_norms.png",
        "fr3_events.png",
    ]
    expected += [f"{n}.npz" for n in present] + [f"{n}_states.png" for n in present]
    for f in expected:
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f

    with open(out / "iiwa_comparison.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0] == IIWA_HEADER
    assert [r[0] for r in rows[1:]] == [m for m, _ in iiwa]
    with open(out / "fr3_cases.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0] == FR3_HEADER
    assert [r[0] for r in rows[1:]] == list(R.FR3_CASES)
    assert [float(r[1]) for r in rows[1:]] == [1e-3, 2e-3, 1e-3, 2e-3]
    assert [float(r[2]) for r in rows[1:]] == [0.0, 0.0, 1.0, 1.0]

    report = (out / "report.md").read_text()
    have_baseline = any(shipped(n) for _, n in baselines)
    for n in (1, 2, 3, 4):
        allowed = ("true", "false") if n > 2 or have_baseline else ("not checked",)
        m = re.search(rf"\*\*Claim {n}: ([a-z ]+)\.\*\*", report)
        assert m and m.group(1) in allowed, (n, m and m.group(1))
    for m, n in baselines:
        if shipped(n):
            label = R.cases._baseline_label(m)
            assert "re-implemented" in label and label in report
        else:
            assert f"preset {n} is not shipped" in report and "not available" in report
    assert "| **proposed** | q [deg], ours |" in report and "| q [deg], paper |" in report  # the paper's beside ours

    with np.load(out / "iiwa14_paper.npz") as z:
        assert z["t"][-1] == pytest.approx(R.QUICK_DURATION_S["iiwa"] - 1e-4)
    from matplotlib import image

    for f in expected:
        if f.endswith(".png"):
            assert (out / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
            img = image.imread(out / f)
            assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 600, f
