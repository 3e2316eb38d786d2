"""A against B: the metrics table (shared by GET /api/compare and petc compare), the CLI and its files."""

from __future__ import annotations

import csv
import math

import pytest

from server.cli import main
from server.studies.compare import METRICS, compare_metrics, format_diff, format_markdown, format_table, settings_diff


def test_the_table_has_a_b_the_difference_and_the_relative_change():
    a = {"transmission_pct": 4.0, "events": 40, "rmse_q_deg": [0.1, 0.3], "violations": {"q": 0, "dq": 2, "u": 0}}
    b = {"transmission_pct": 3.0, "events": 30, "rmse_q_deg": [0.2, float("nan")], "violations": {"q": 0, "dq": 1, "u": 0}}
    rows = {r["metric"]: r for r in compare_metrics(a, b)}
    keys = [m[0] for m in METRICS]
    at = keys.index("rmse_q_deg_max") + 1
    assert [r for r in rows] == [*keys[:at], "rmse_q_deg_j1", "rmse_q_deg_j2", *keys[at:]]  # each joint's RMSE
    j1, j2 = rows["rmse_q_deg_j1"], rows["rmse_q_deg_j2"]
    assert (j1["a"], j1["b"], j1["label"], j1["unit"]) == (0.1, 0.2, "RMSE of q, J1", "deg")
    assert j1["diff"] == pytest.approx(0.1) and j1["rel_pct"] == pytest.approx(100.0)
    assert (j2["a"], j2["b"], j2["diff"]) == (0.3, None, None)  # a NaN joint: no value
    assert [r["metric"] for r in compare_metrics(a, {"rmse_q_deg": [0.1, 0.2, 0.3]})].count("rmse_q_deg_j3") == 1
    tx = rows["transmission_pct"]
    assert (tx["a"], tx["b"], tx["diff"], tx["rel_pct"]) == (4.0, 3.0, -1.0, -25.0)
    assert rows["rmse_q_deg_max"]["a"] == 0.3 and rows["rmse_q_deg_max"]["b"] == 0.2  # NaN joints are left out
    assert rows["violations_dq"]["diff"] == -1 and rows["violations_q"]["rel_pct"] is None  # A = 0: no relative change
    assert rows["iet_mean_ms"]["a"] is None and rows["iet_mean_ms"]["diff"] is None  # missing: no value
    md = format_markdown(list(rows.values()), "a.npz", "b.npz")
    assert "| transmission [%] | 4 | 3 | -1 | -25.0 % |" in md
    assert "| RMSE of q, J2 [deg] | 0.3 | - | - | - |" in md
    assert "transmission [%]" in format_table(list(rows.values()))


def test_the_settings_diff_names_each_differing_leaf_and_skips_labels():
    a = {"name": "x", "trigger": {"alpha": 0.1, "h": 1e-3}, "limits": {"u_hi": [1.0, 2.0]}, "paper": {"tx": 6.2}}
    b = {"name": "y", "trigger": {"alpha": 0.2, "h": 1e-3}, "limits": {"u_hi": [1.0, 3.0]}, "paper": {"tx": 9.9}}
    diff = settings_diff(a, b)
    assert diff == [("limits.u_hi", [1.0, 2.0], [1.0, 3.0]), ("trigger.alpha", 0.1, 0.2)]
    assert format_diff(diff, limit=1) == "limits.u_hi: [1.0, 2.0] -> [1.0, 3.0]; +1 more"
    assert format_diff(settings_diff(a, a)) == "same settings"


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    d = tmp_path_factory.mktemp("records")
    for name, alpha in (("a", 0.005), ("b", 0.05)):
        args = ["simulate", "--preset", "fr3_paper_h1", "--set", "simulation.duration=2", "--set", f"trigger.alpha={alpha}"]
        assert main([*args, "--out", str(d / f"{name}.npz")]) == 0
    return d


def test_petc_compare_prints_the_table_and_writes_the_files(records, tmp_path, capsys):
    capsys.readouterr()
    out = tmp_path / "cmp"
    assert main(["compare", str(records / "a.npz"), str(records / "b.npz"), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "A: fr3_paper_h1 (a.npz)" in text and "transmission [%]" in text and "compare.md" in text
    assert "settings that differ (A -> B): trigger.alpha: 0.005 -> 0.05\n" in text  # the one setting that differs
    with (out / "compare.csv").open() as f:
        rows = {r["metric"]: r for r in csv.DictReader(f)}
    tx = rows["transmission_pct"]
    a, b = float(tx["a"]), float(tx["b"])
    assert b < a, "a larger alpha transmits less (eq:petc_mechanism)"
    assert float(tx["diff"]) == pytest.approx(b - a) and float(tx["rel_pct"]) < 0
    assert int(rows["events"]["a"]) > int(rows["events"]["b"]) > 0
    md = (out / "compare.md").read_text()
    assert "| transmission [%] |" in md and "compare_norms.png" in md and "trigger.alpha: 0.005 -> 0.05" in md
    for png in ("compare_norms.png", "compare_iet.png"):
        data = (out / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, png
    assert math.isfinite(float(rows["iet_mean_ms"]["a"]))


@pytest.mark.parametrize(
    "make, needle",
    [
        (lambda d: d / "missing.npz", "no such file"),
        (lambda d: (d / "junk.npz").write_bytes(b"not a zip") and d / "junk.npz", "not a run record"),
        (lambda d: (d / "x.txt").write_text("hello") and d / "x.txt", "not a run record"),
    ],
)
def test_bad_files_get_a_message_and_exit_2(records, tmp_path, make, needle, capsys):
    bad = make(tmp_path)
    capsys.readouterr()
    assert main(["compare", str(records / "a.npz"), str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("petc compare: ") and needle in err and str(bad) in err and "Traceback" not in err


def test_an_npz_without_the_record_arrays_is_refused(records, tmp_path, capsys):
    import numpy as np

    np.savez(tmp_path / "other.npz", params=np.array('{"name": "x"}'), t=np.zeros(3))
    assert main(["compare", str(tmp_path / "other.npz"), str(records / "b.npz")]) == 2
    assert "missing arrays q, dq" in capsys.readouterr().err


def test_the_norms_figures_title_wraps_a_long_k_list_inside_the_figure(tmp_path):
    from server.studies.compare import A_COLOUR, B_COLOUR, TITLE_WIDTH, figure_norms, load_compare_run

    K = "[341.123, 324.5, 128.25, 224.125, 196.0625, 64.03125, 64.015625]"
    for name, sets in (("a", []), ("b", [f"controller.K={K}", "trigger.alpha=0.05", "controller.omega=6", "controller.rho=4"])):
        args = ["simulate", "--preset", "fr3_paper_h1", "--set", "simulation.duration=0.2"]
        assert main([*args, *(x for s in sets for x in ("--set", s)), "--out", str(tmp_path / f"{name}.npz")]) == 0
    fig = figure_norms(load_compare_run(tmp_path / "a.npz"), load_compare_run(tmp_path / "b.npz"))
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    title = fig.get_suptitle()
    assert all(len(line) <= TITLE_WIDTH for line in title.splitlines())
    flat = " ".join(line.strip() for line in title.splitlines())
    assert K in flat and "controller.omega: 5.0 -> 6.0" in flat and "and 1 more" in flat  # 4 differ, 3 shown
    box, page = fig._suptitle.get_window_extent(canvas.get_renderer()), fig.bbox
    assert box.x0 >= page.x0 and box.x1 <= page.x1 and box.y1 <= page.y1  # nothing cut off
    # A in the dashboard's violet, B in its orange: the same colours as the page.
    from ui._plots import A_COLOR

    assert A_COLOUR == A_COLOR
    lines = fig.axes[0].get_lines()
    assert [ln.get_color() for ln in lines] == [A_COLOUR, B_COLOUR]


def test_diff_title_says_when_nothing_differs():
    from server.studies.compare import diff_title

    assert diff_title([]) == "B has the same settings as A"
    assert diff_title([("trigger.alpha", 0.1, 0.2)]) == "B differs in:\ntrigger.alpha: 0.1 -> 0.2"
