"""The h sweep of Remark rem:PETC: parsing --h, a real tiny sweep, its CSV and PNG, the CLI."""

from __future__ import annotations

import csv
import math
import subprocess
import sys

import pytest

from server.studies.sweep import COLUMNS, MAX_VALUES, SweepError, parse_h, plot, sweep_h, write_csv

DT = 1e-4


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "server.cli", *args], capture_output=True, text=True, timeout=120, cwd=cwd)


# --- parsing --h ----------------------------------------------------------------------------------


def test_range_is_linear_inclusive_and_snapped():
    assert parse_h("0.1e-3:1e-3:10", DT) == pytest.approx([k * DT for k in range(1, 11)])
    hs = parse_h("0.1e-3:5e-3:12", DT)
    assert hs[0] == pytest.approx(1e-4) and hs[-1] == pytest.approx(5e-3)
    assert len(hs) == 12
    for h in hs:  # every value is a whole multiple of dt, exactly as the preset check wants it
        assert abs(h / DT - round(h / DT)) < 1e-9


def test_snapping_rounds_to_the_nearest_multiple_and_drops_duplicates():
    assert parse_h("0.00014,0.00016", DT) == pytest.approx([1e-4, 2e-4])
    assert parse_h("0.2e-3,0.21e-3,0.19e-3", DT) == pytest.approx([2e-4])  # all round to 2 dt
    assert parse_h("0.1e-3:0.3e-3:7", DT) == pytest.approx([1e-4, 2e-4, 3e-4])
    assert parse_h("0.00001", DT) == pytest.approx([1e-4])  # below dt / 2: runs at dt
    assert parse_h("3e-4", DT) == [0.0003]  # not 0.00030000000000000003


def test_list_and_single_values_are_sorted():
    assert parse_h("1e-3, 0.2e-3,0.5e-3", DT) == pytest.approx([2e-4, 5e-4, 1e-3])
    assert parse_h("0.5e-3", DT) == pytest.approx([5e-4])
    assert parse_h("0.5e-3:2e-3:1", DT) == pytest.approx([5e-4])


@pytest.mark.parametrize(
    "text, needles",
    [
        ("0:1e-3:5", ["--h", "A", "> 0"]),
        ("-1e-3:1e-3:5", ["--h", "A", "> 0"]),
        ("2e-3:1e-3:5", ["--h", "B", "below A", "0 < A <= B"]),
        ("1e-4:1e-3:0", ["--h", "N = 0", f"1 <= N <= {MAX_VALUES}"]),
        ("1e-4:1e-3:201", ["--h", "N = 201", f"1 <= N <= {MAX_VALUES}"]),
        ("1e-4:1e-3:2.5", ["--h", "whole number", f"1 <= N <= {MAX_VALUES}"]),
        ("1e-4:1e-3", ["--h", "A:B:N"]),
        ("1e-4:x:3", ["--h", "'x'", "not a number"]),
        ("1e-4,,2e-4", ["--h", "empty"]),
        ("1e-4,-2e-4", ["--h", "> 0"]),
        ("", ["--h", "empty"]),
        ("nan", ["--h", "finite"]),
        (",".join(["1e-4"] * 201), ["--h", "201", f"at most {MAX_VALUES}"]),
    ],
)
def test_refusals_name_the_flag_and_the_allowed_range(text, needles):
    with pytest.raises(SweepError) as ei:
        parse_h(text, DT)
    for n in needles:
        assert n in str(ei.value), (n, str(ei.value))


# --- a real sweep ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    hs = parse_h("0.2e-3,0.5e-3,1e-3", DT)
    seen = []
    result = sweep_h("iiwa14_hold", hs, duration=0.05, jobs=2, progress=seen.append, h_star=0.7e-3)
    out = tmp_path_factory.mktemp("sweep")
    return result, seen, write_csv(result, out / "s.csv"), plot(result, out / "s.png")


def test_tiny_sweep_csv_has_one_row_per_h_within_the_petc_ceiling(tiny):
    result, seen, csv_path, _ = tiny
    assert result.jobs == 2 and result.dt == DT and result.duration == 0.05 and result.mode == "petc"
    assert seen and seen[-1] == 1.0 and seen == sorted(seen)
    with csv_path.open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == list(COLUMNS)
    assert [float(r["h_s"]) for r in rows] == pytest.approx([2e-4, 5e-4, 1e-3])
    tx = [float(r["transmission_pct"]) for r in rows]
    assert all(a >= b for a, b in zip(tx, tx[1:])), tx
    for r in rows:
        h = float(r["h_s"])
        assert r["error"] == ""
        # PETC checks the trigger only every h: at most one event per instant, so transmission
        # <= 100 dt / h (500 samples, h/dt in {2, 5, 10}: exact). Fails if h was not applied.
        assert float(r["transmission_pct"]) <= 100 * DT / h + 1e-9, r
        assert 0 < int(r["events"]) <= round(0.05 / h)
        assert float(r["iet_min_s"]) >= h - 1e-12
        # the run ends before T = 4 s: no steady state, written as nan
        assert math.isnan(float(r["rmse_q_deg_max"])) and math.isnan(float(r["rmse_dq_deg_s_max"]))
        for k in ("barrier_breaches", "violations_q", "violations_dq", "violations_u"):
            assert int(r[k]) >= 0
        assert float(r["max_xi_over_omega"]) > 0


def test_tiny_sweep_png_is_a_real_png(tiny):
    png = tiny[3]
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 10_000


def test_a_bad_override_or_an_h_longer_than_the_run_is_refused_before_running():
    from server.schema import PresetError

    with pytest.raises(PresetError, match="trigger.alpha"):
        sweep_h("iiwa14_hold", [2e-4], overrides=["trigger.alpha=2"], duration=0.05, jobs=1)
    with pytest.raises(PresetError, match="multiple"):
        sweep_h("iiwa14_hold", [1.5e-4], duration=0.05, jobs=1)
    with pytest.raises(SweepError, match="longer than the run"):
        sweep_h("iiwa14_hold", [2e-3], duration=1e-3, jobs=1)


# --- the CLI --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "h, needles",
    [
        ("0:1e-3:5", ["--h", "> 0"]),
        ("1e-4:1e-3:500", ["--h", "N = 500", "1 <= N <= 200"]),
        ("2e-3:1e-3:3", ["--h", "below A"]),
    ],
)
def test_cli_refuses_a_bad_h_with_exit_2(h, needles, tmp_path):
    r = run_cli("sweep-h", "--preset", "iiwa14_hold", "--h", h, "--out", str(tmp_path / "o"))
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    assert r.stderr.startswith("petc sweep-h: ")
    for n in needles:
        assert n in r.stderr, (n, r.stderr)
    assert not (tmp_path / "o").exists()


def test_cli_sweep_writes_csv_and_png_and_prints_the_table(tmp_path):
    r = run_cli(
        "sweep-h",
        "--preset",
        "iiwa14_hold",
        "--h",
        "0.2e-3,0.55e-3",
        "--duration",
        "0.02",
        "--jobs",
        "1",
        "--h-star",
        "4e-4",
        "--out",
        str(tmp_path),
    )
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "sweep_h_iiwa14_hold.csv").exists() and (tmp_path / "sweep_h_iiwa14_hold.png").exists()
    assert "h* = 0.4 ms" in r.stdout and "sweep_h_iiwa14_hold.csv" in r.stdout
    assert "0.6" in r.stdout  # 0.55 ms was rounded to 6 dt and the table shows the h that ran
    assert r.stderr == ""  # no terminal: no progress bar


def test_a_failed_run_is_a_row_of_nan_with_its_error_in_csv_table_and_plot(tmp_path):
    from server.studies.sweep import SweepResult, _row, format_sweep_table

    ok = {
        "transmission_pct": 50.0,
        "events": 5,
        "iet_min_s": 2e-4,
        "iet_mean_s": 2e-4,
        "rmse_q_deg": [0.1, 0.2],
        "rmse_dq_deg_s": [1.0, 3.0],
        "barrier_breaches": 0,
        "violations": {"q": 0, "dq": 1, "u": 0},
        "max_xi_over_omega": 0.5,
    }
    res = SweepResult(
        preset="x",
        rows=[_row(2e-4, ok), _row(1e-3, None, "the physics diverged at t = 0.1 s")],
        dt=DT,
        duration=5.0,
        T=4.0,
        mode="petc",
    )
    assert res.rows[0]["rmse_q_deg_max"] == 0.2 and res.rows[0]["rmse_dq_deg_s_max"] == 3.0
    text = format_sweep_table(res)
    assert "failed: the physics diverged" in text
    with write_csv(res, tmp_path / "s.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert rows[1]["error"].startswith("the physics diverged") and rows[1]["transmission_pct"] == "nan"
    assert plot(res, tmp_path / "s.png").read_bytes()[:4] == b"\x89PNG"


def test_the_figure_marks_the_h_where_limits_were_violated(tmp_path):
    """Red crosses on both panels at each h whose run left a limit, with a legend entry; none when no run did."""
    from server.studies.sweep import VIOLATED_LABEL, SweepResult, _row, figure, violated

    def m(viol):
        return {
            "transmission_pct": 40.0,
            "events": 5,
            "iet_min_s": 2e-4,
            "iet_mean_s": 2e-4,
            "rmse_q_deg": [0.1, 0.2],
            "rmse_dq_deg_s": [1.0, 3.0],
            "barrier_breaches": 0,
            "violations": dict(zip(("q", "dq", "u"), viol)),
            "max_xi_over_omega": 0.5,
        }

    rows = [_row(2e-4, m((0, 0, 0))), _row(5e-4, m((0, 3, 0))), _row(1e-3, m((2, 0, 9))), _row(2e-3, None, "diverged")]
    res = SweepResult(preset="x", rows=rows, dt=DT, duration=5.0, T=4.0, mode="petc")
    assert [r["h_s"] for r in violated(res)] == [5e-4, 1e-3]  # the failed run is not counted as a violation
    fig = figure(res)
    ax1, ax2 = fig.axes[0], fig.axes[1]
    for ax in (ax1, ax2):
        marks = [c for c in ax.collections if c.get_label() == VIOLATED_LABEL]
        assert len(marks) == 1, ax
        assert marks[0].get_offsets()[:, 0].tolist() == pytest.approx([0.5, 1.0])  # [ms]
        assert VIOLATED_LABEL in [t.get_text() for t in ax.get_legend().get_texts()]
    assert plot(res, tmp_path / "s.png").read_bytes()[:4] == b"\x89PNG"

    clean = SweepResult(preset="x", rows=rows[:1], dt=DT, duration=5.0, T=4.0, mode="petc")
    assert violated(clean) == []
    assert all(c.get_label() != VIOLATED_LABEL for ax in figure(clean).axes for c in ax.collections)

    short = SweepResult(
        preset="x", rows=[_row(5e-4, {**m((0, 1, 0)), "rmse_q_deg": [math.nan]})], dt=DT, duration=3.0, T=4.0, mode="petc"
    )
    assert [c.get_label() for c in figure(short).axes[1].collections] == [VIOLATED_LABEL]  # no steady state: still marked
