"""petc tune (server/studies/tune/): the space from the schema, the study's determinism on a local pool
and on Ray, the Pareto presets that petc simulate reproduces, resume after a stop, and bad input."""

from __future__ import annotations

import csv
import json
import math
import threading
from pathlib import Path

import pytest

from server.cli import main
from server.schema import load_preset
from server.studies import tune
from server.studies.tune.study import _aggregate

# fr3 at 1 kHz, 5 s (T = 4 s): a trial is about 0.1 s of loop.
SHORT = ["--preset", "fr3_paper_h1", "--duration", "5"]


def _space_file(tmp_path: Path, text: str, name: str = "space.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _small_space(tmp_path: Path) -> Path:
    return _space_file(
        tmp_path,
        "trigger.alpha: [0.005, 0.2]\ntrigger.h: [0.001, 0.004]\ncontroller.K: [0.5, 2]\n"
        "trigger.beta0: fixed\ncontroller.rho: fixed\ncontroller.omega: fixed\ncontroller.gamma1: fixed\ncontroller.gamma2: fixed\n",
    )


def _small_study(tmp_path: Path, out: Path, trials: int) -> list[str]:
    """The flags of a small fr3 study (after ``tune``) on two workers."""
    space = str(_small_space(tmp_path))
    return [*SHORT, "--trials", str(trials), "--population", "4", "--jobs", "2", "--space", space, "--out", str(out)]


def _trials(path: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(path.open())]


# -- the space ---------------------------------------------------------------


def test_the_default_space_is_the_schemas_ranges() -> None:
    p = load_preset("iiwa14_paper")
    dims = {d.path: d for d in tune.build_space(p)}
    # the fields the schema marks tune=True, in the schema's order
    assert list(dims) == list(tune.DEFAULT_FIELDS) == [
        "controller.K", "controller.rho", "controller.omega", "controller.gamma1", "controller.gamma2",
        "trigger.h", "trigger.alpha", "trigger.beta0",
    ]  # fmt: skip
    alpha = dims["trigger.alpha"]  # (0, 1): open at 0 -> OPEN_FLOOR x 1, open at 1 -> just below
    assert alpha.lo == pytest.approx(tune.OPEN_FLOOR) and alpha.hi < 1 and alpha.log
    h = dims["trigger.h"]  # (0, 1] s in whole multiples of dt = 1e-4 s
    assert (h.kind, h.lo, h.hi, h.log) == ("steps", 1, 10000, True)
    k = dims["controller.K"]  # per joint (0, 1e5]: a scale up to 1e5 / max K = 1e5 / 8000
    assert k.kind == "scale" and k.hi == pytest.approx(12.5) and k.name == "controller.K_scale"
    g2 = dims["controller.gamma2"]
    assert g2.hi == pytest.approx(1 / math.sqrt(2))


def test_a_space_file_narrows_widens_and_fixes(tmp_path: Path) -> None:
    p = load_preset("fr3_paper_h1")
    spec = tune.load_space_file(
        _space_file(tmp_path, "trigger.alpha: [0.01, 0.05]\ncontroller.T: {lo: 2, hi: 6, log: false}\ncontroller.rho: fixed\n")
    )
    dims = {d.path: d for d in tune.build_space(p, spec)}
    assert (dims["trigger.alpha"].lo, dims["trigger.alpha"].hi, dims["trigger.alpha"].log) == (0.01, 0.05, False)
    assert "controller.rho" not in dims and dims["controller.T"].hi == 6
    s = tune.settings_of(
        list(dims.values()),
        {"trigger.h_steps": 3, "controller.K_scale": 0.5, **{d.name: 1.0 for d in dims.values() if d.kind == "float"}},
        p,
    )
    assert s["trigger.h"] == 0.003 and s["controller.K"] == [0.5 * k for k in p.controller.K]


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("trigger.alpah: [0.01, 0.1]\n", "unknown field 'trigger.alpah' (did you mean trigger.alpha?)"),
        ("trigger.alpha: [0.01, 1.5]\n", "trigger.alpha: [0.01, 1.5] is outside the allowed range (0, 1)"),
        ("controller.K: [0.5, 1000]\n", "controller.K: [0.5, 1000] is outside the allowed range"),
        ("trigger.h: [0.0015, 0.003]\n", "must be whole multiples of dt = 0.001 s"),
        ("limits.u_hi: [1, 2]\n", "limits.u_hi is not a searchable number"),
        ("trigger.alpha: 0.1\n", "expected [lo, hi]"),
    ],
)
def test_bad_space_files_exit_2_naming_the_field(tmp_path: Path, capsys, text: str, says: str) -> None:
    out = tmp_path / "out"
    rc = main(["tune", *SHORT, "--trials", "2", "--space", str(_space_file(tmp_path, text)), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and says in err and "Traceback" not in err
    assert not out.exists()  # no half-written study


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--objectives", "transmission,speed"], "unknown objective 'speed'; allowed: transmission, rmse"),
        (["--ray", "127.0.0.1:1"], "--ray 127.0.0.1:1: no Ray cluster answers there"),
        (["--trials", "0"], "--trials 0 is outside the allowed range 1-100000"),
        (["--duration", "3"], "ends before T = 4 s"),
    ],
)
def test_bad_flags_exit_2_and_write_nothing(tmp_path: Path, capsys, args: list[str], says: str) -> None:
    out = tmp_path / "out"
    base = ["tune", *SHORT, "--trials", "2", "--out", str(out)]
    rc = main(
        base + args
        if "--duration" not in args
        else ["tune", "--preset", "fr3_paper_h1", "--trials", "2", "--out", str(out), *args]
    )
    err = capsys.readouterr().err
    assert rc == 2 and says in err and "Traceback" not in err
    assert not out.exists()


def test_a_scenario_may_not_set_a_searched_field(tmp_path: Path, capsys) -> None:
    sc = _space_file(tmp_path, "trigger.alpha: 0.1\n", "s.yaml")
    rc = main(["tune", *SHORT, "--trials", "2", "--scenario", str(sc), "--out", str(tmp_path / "o")])
    assert rc == 2 and "trigger.alpha is searched by the study" in capsys.readouterr().err
    sc.write_text("plant.payload_kg: 50\n")
    rc = main(["tune", *SHORT, "--trials", "2", "--scenario", str(sc), "--out", str(tmp_path / "o")])
    assert rc == 2 and "payload_kg" in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_constraint_values_are_the_runs_limits_after_T() -> None:
    m = {"violations_steady": {"q": 0, "dq": 3, "u": 0}, "barrier_breaches": 2, "iet_min_s": 0.001}
    m["rmse_q_deg"] = [0.1, 0.3, float("nan")]
    assert tune.constraint_values(m, 0.002) == [0.0, 3.0, 0.0, 2.0, pytest.approx(0.001), 0.0]  # no cap
    assert tune.constraint_values(m, 0.002, 0.2)[5] == pytest.approx(0.1)  # 0.3 deg: 0.1 over the cap
    assert tune.constraint_values(m, 0.002, 0.5)[5] == 0.0
    m = {"violations_steady": {"q": 0, "dq": 0, "u": 0}, "barrier_breaches": 0, "iet_min_s": None, "rmse_q_deg": []}
    assert tune.constraint_values(m, 0.002) == [0.0] * 6
    assert tune.constraint_values(m, 0.002, 0.2)[5] == float("inf")  # no RMSE (a run ending before T): not within any cap


# -- the study ----------------------------------------------------------------


def _cfg(tmp_path: Path, name: str, **kw) -> tune.TuneConfig:
    p = load_preset("fr3_paper_h1")
    space = tune.build_space(p, tune.load_space_file(_small_space(tmp_path)))
    kw.setdefault("trials", 8)
    kw.setdefault("population", 4)
    return tune.TuneConfig(preset=p, space=space, out=tmp_path / name, duration=5.0, **kw)


def test_the_same_seed_gives_the_same_trials_on_any_number_of_workers(tmp_path: Path) -> None:
    a = tune.run_study(_cfg(tmp_path, "a", jobs=2))
    b = tune.run_study(_cfg(tmp_path, "b", jobs=1))
    c = tune.run_study(_cfg(tmp_path, "c", jobs=1, seed=1))
    key = lambda r: {k: v for k, v in r.items() if k != "wall_s"}  # noqa: E731
    assert [key(r) for r in a.rows] == [key(r) for r in b.rows]
    assert len(a.rows) == 8 and all(r["state"] == "COMPLETE" for r in a.rows)
    # trial 0 is the preset as it is; then NSGA-II's first generation (four random draws), then its second
    assert a.rows[0]["trigger.alpha"] == 0.03 and a.rows[0]["controller.K_scale"] == 1.0 and a.rows[0]["trigger.h_steps"] == 1
    assert a.start["number"] == 0 and a.start["transmission"] == a.rows[0]["transmission"]
    assert len({r["trigger.alpha"] for r in a.rows[1:5]}) == 4
    assert [r["trigger.alpha"] for r in a.rows[1:]] != [r["trigger.alpha"] for r in c.rows[1:]]  # the seed matters
    gens = [t.system_attrs.get("NSGAIISampler:generation") for t in a.study.trials]
    assert gens == [None, 0, 0, 0, 0, 1, 1, 1]


def test_ray_gives_the_same_trials_as_the_local_pool(tmp_path: Path) -> None:
    ray = pytest.importorskip("ray")
    local = tune.run_study(_cfg(tmp_path, "local", jobs=2))
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        cfg = _cfg(tmp_path, "ray", ray="auto")
        pool = tune.make_pool(cfg)
        assert pool.where == "Ray (2 CPUs)"
        on_ray = tune.run_study(cfg, pool=pool)
    finally:
        ray.shutdown()
    key = lambda r: {k: v for k, v in r.items() if k != "wall_s"}  # noqa: E731
    assert [key(r) for r in on_ray.rows] == [key(r) for r in local.rows]


def test_outputs_and_a_pareto_preset_reproduced_by_petc_simulate(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    rc = main(["tune", *_small_study(tmp_path, out, 8)])
    text = capsys.readouterr().out
    assert rc == 0, text
    rows = list(csv.DictReader((out / "trials.csv").open()))
    front = list(csv.DictReader((out / "pareto.csv").open()))
    assert len(rows) == 8 and front and all(r["feasible"] == "True" and r["pareto"] == "True" for r in front)
    assert {
        "trigger.alpha",
        "trigger.h_steps",
        "trigger.h",
        "controller.K_scale",
        "transmission",
        "rmse",
        *tune.CONSTRAINTS,
    } <= set(rows[0])
    assert (out / "pareto.png").stat().st_size > 10_000
    # no point of the front is dominated by a feasible trial
    feas = [(float(r["transmission"]), float(r["rmse"])) for r in rows if r["feasible"] == "True"]
    for r in front:
        t, e = float(r["transmission"]), float(r["rmse"])
        assert not any(a <= t and b <= e and (a < t or b < e) for a, b in feas)
    r = front[0]
    yaml_path = out / "pareto" / f"fr3_paper_h1_t{r['number']}.yaml"
    assert main(["simulate", "--preset", str(yaml_path), "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["transmission_pct"] == pytest.approx(float(r["transmission"]), rel=1e-12)
    assert max(m["rmse_q_deg"]) == pytest.approx(float(r["rmse"]), rel=1e-12)
    assert m["sim_s"] == pytest.approx(5.0)


def test_a_stopped_study_keeps_its_trials_and_a_rerun_resumes_it(tmp_path: Path) -> None:
    stop = threading.Event()
    seen = []

    def progress(done: int, total: int) -> None:
        seen.append(done)
        if done >= 6:  # in the second round (the first is the preset and four draws)
            stop.set()

    cfg = _cfg(tmp_path, "s", jobs=1, trials=12)
    first = tune.run_study(cfg, progress=progress, stop=stop)
    assert first.interrupted
    told = [r for r in first.rows if r["state"] == "COMPLETE"]
    assert 6 <= len(told) < 12
    cut = [t for t in first.study.trials if t.user_attrs.get("interrupted")]
    assert cut  # the rest of the round is marked, and does not count
    again = tune.run_study(_cfg(tmp_path, "s", jobs=1, trials=12))
    assert not again.interrupted
    assert sum(1 for r in again.rows if r["state"] == "COMPLETE") == 12
    assert [r["number"] for r in again.rows[: len(told)]] == [r["number"] for r in told]
    with pytest.raises(tune.TuneError, match="holds a study of other settings .*seed"):
        tune.run_study(_cfg(tmp_path, "s", jobs=1, trials=12, seed=5))


def test_a_run_that_fails_is_a_failed_trial_with_its_error(tmp_path: Path) -> None:
    p = load_preset("fr3_paper_h1")
    bad = tune.evaluate(
        {"base": p.model_dump(mode="json"), "settings": {"controller.omega": -1.0}, "scenarios": [], "duration": 5.0}
    )
    assert bad["runs"] == [] and "controller.omega" in bad["error"]

    class Diverging(tune.LocalPool):  # the second trial of each round: as a run whose physics diverged
        def map(self, tasks, on_result=None, stop=None):
            def hook(i, res):
                on_result(i, {"runs": [], "error": "the physics diverged at t = 0.1 s"} if i == 1 else res)

            return super().map(tasks, hook, stop)

    res = tune.run_study(_cfg(tmp_path, "d", trials=4), pool=Diverging(1))
    assert [r["state"] for r in res.rows] == ["COMPLETE", "FAIL", "COMPLETE", "COMPLETE"]
    assert res.rows[1]["error"] == "the physics diverged at t = 0.1 s" and not res.rows[1]["feasible"]
    assert all(r["number"] != 1 for r in res.front)


def test_scenarios_keep_the_worst(tmp_path: Path) -> None:
    p = load_preset("fr3_paper_h1")
    space = tune.build_space(p, tune.load_space_file(_small_space(tmp_path)))
    heavy = tune.load_scenario(_space_file(tmp_path, "plant:\n  payload_kg: 2.0\n", "heavy.yaml"), p, space)
    assert heavy == tune.Scenario("heavy", (("plant.payload_kg", 2.0),))
    base = p.model_dump(mode="json")
    settings = {"trigger.alpha": 0.03}
    light = tune.evaluate({"base": base, "settings": settings, "scenarios": [], "duration": 5.0})["runs"][0]
    both = tune.evaluate(
        {
            "base": base,
            "settings": settings,
            "scenarios": [["light", []], ["heavy", [["plant.payload_kg", 2.0]]]],
            "duration": 5.0,
        }
    )["runs"]
    assert both[0]["transmission_pct"] == light["transmission_pct"]
    cfg = tune.TuneConfig(preset=p, space=space, scenarios=[tune.Scenario("light", ()), heavy], duration=5.0)
    values, _ = _aggregate(cfg, {"runs": both}, 0.001)
    assert values == [max(r["transmission_pct"] for r in both), max(max(r["rmse_q_deg"]) for r in both)]
    assert both[1]["rmse_q_deg"] != both[0]["rmse_q_deg"]  # the payload changes the run


def test_ctrl_c_keeps_the_study_and_the_same_command_resumes_it(tmp_path: Path) -> None:
    """SIGINT to the whole process group (a terminal's Ctrl+C) mid-study: exit 130, no traceback, the finished
    trials kept in the journal; the same command then completes the study, as one run through would."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "server.cli",
        "tune",
        *_small_study(tmp_path, out, 40),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    journal = out / "study.journal"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not journal.exists() or journal.read_text().count('"state":1,') < 6):
        time.sleep(0.2)  # six trials told (state 1 = COMPLETE in the journal)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "run the same command to resume" in err
    cfg = _cfg(tmp_path, "out", trials=40)
    cfg.out = out
    kept = [t for t in tune.open_study(cfg).trials if t.state.name == "COMPLETE"]
    assert 6 <= len(kept) < 40
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    rows = list(csv.DictReader((out / "trials.csv").open()))
    assert sum(1 for r in rows if r["state"] == "COMPLETE") == 40
    # wherever it was stopped, the resumed study holds the trials of one run through
    assert main(["tune", *_small_study(tmp_path, tmp_path / "whole", 40)]) == 0
    assert _trials(out / "trials.csv") == _trials(tmp_path / "whole" / "trials.csv")


def test_workers_exit_when_the_study_process_is_killed() -> None:
    """A study process killed outright (kill -9, or a dashboard's driver terminated) leaves no worker behind."""
    import os
    import signal
    import subprocess
    import sys
    import time

    code = (
        "import time\nfrom server.studies.tune import LocalPool\np = LocalPool(2, in_process=False)\n"
        "[f.result() for f in [p._pool.submit(time.sleep, 0.5) for _ in range(2)]]\n"
        "print(' '.join(str(pid) for pid in p._pool._processes), flush=True)\ntime.sleep(60)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    pids = [int(x) for x in proc.stdout.readline().split()]
    assert len(pids) == 2
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()

    def alive(pid: int) -> bool:
        try:
            return open(f"/proc/{pid}/stat").read().split()[2] != "Z"
        except FileNotFoundError:
            return False

    deadline = time.monotonic() + 10
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(alive(p) for p in pids)


def test_the_dashboards_studies_go_beside_the_user_presets_unless_told(monkeypatch, tmp_path: Path) -> None:
    monkeypatch.setenv("PETC_TUNE_DIR", str(tmp_path / "studies"))
    assert tune.default_root() == tmp_path / "studies"
    monkeypatch.delenv("PETC_TUNE_DIR")
    monkeypatch.setenv("PETC_PRESETS_DIR", str(tmp_path / "presets"))
    assert tune.default_root() == tmp_path / "tune"
    cfg = tune.TuneJob(tmp_path / "root").configure(load_preset("fr3_paper_h1"), fields=["trigger.alpha"], trials=4)
    assert cfg.out.parent == tmp_path / "root" and cfg.out.name.startswith("fr3_paper_h1-") and not cfg.out.exists()


# -- the error cap, the front's points ------------------------------------------


def _wide_space(tmp_path: Path) -> Path:
    """alpha, h and K wide enough that some feasible trials (no cap) track worse than 0.2 deg."""
    return _space_file(
        tmp_path,
        "trigger.alpha: [0.005, 0.9]\ntrigger.h: [0.001, 0.02]\ncontroller.K: [0.05, 2]\n"
        "trigger.beta0: fixed\ncontroller.rho: fixed\ncontroller.omega: fixed\ncontroller.gamma1: fixed\ncontroller.gamma2: fixed\n",
        "wide.yaml",
    )


def _wide_study(tmp_path: Path, out: Path, *extra: str) -> list[dict[str, str]]:
    args = [
        *SHORT,
        "--trials",
        "12",
        "--population",
        "6",
        "--jobs",
        "2",
        "--space",
        str(_wide_space(tmp_path)),
        "--out",
        str(out),
    ]
    assert main(["tune", *args, *extra]) == 0
    return list(csv.DictReader((out / "trials.csv").open()))


def test_max_rmse_keeps_every_feasible_trial_within_the_cap(tmp_path: Path, capsys) -> None:
    free = _wide_study(tmp_path, tmp_path / "free")
    assert any(r["feasible"] == "True" and float(r["rmse"]) > 0.2 for r in free)  # without a cap, some are over
    capped = _wide_study(tmp_path, tmp_path / "capped", "--max-rmse", "0.2")
    assert "error cap: max RMSE 0.2 deg" in capsys.readouterr().out
    feasible = [r for r in capped if r["feasible"] == "True"]
    assert feasible and all(float(r["rmse"]) <= 0.2 for r in feasible)
    over = [r for r in capped if r["state"] == "COMPLETE" and float(r["rmse"]) > 0.2]
    assert over and all(r["feasible"] == "False" and float(r["rmse_over_cap"]) > 0 for r in over)
    for r in capped:  # the constraint's value is the excess over the cap, in degrees
        if r["state"] == "COMPLETE":
            assert float(r["rmse_over_cap"]) == pytest.approx(max(0.0, float(r["rmse"]) - 0.2))
    front = list(csv.DictReader((tmp_path / "capped" / "pareto.csv").open()))
    assert front and all(float(r["rmse"]) <= 0.2 for r in front)


def test_a_cap_relative_to_the_start_is_resolved_from_trial_0_and_kept(tmp_path: Path, capsys) -> None:
    rows = _wide_study(tmp_path, tmp_path / "x3", "--max-rmse", "3x")
    start = float(rows[0]["rmse"])
    assert f"error cap: max RMSE {3 * start:.4g} deg (3x the starting point's" in capsys.readouterr().out
    for r in rows:
        if r["state"] == "COMPLETE":
            assert float(r["rmse_over_cap"]) == pytest.approx(max(0.0, float(r["rmse"]) - 3 * start))
            assert (r["feasible"] == "True") <= (float(r["rmse"]) <= 3 * start)
    cfg = _cfg(tmp_path, "x3", trials=12, population=6, max_rmse=tune.parse_max_rmse("3x"))
    cfg.space = tune.build_space(cfg.preset, tune.load_space_file(_wide_space(tmp_path)))
    cfg.out = tmp_path / "x3"
    assert tune.cap_of(cfg, tune.open_study(cfg)) == pytest.approx(3 * start)  # stored with the study: a rerun keeps it


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("0", "--max-rmse '0': outside (0, 180] deg"),
        ("abc", "--max-rmse 'abc': allowed: a number of degrees"),
        ("0.5x", "the multiple is outside [1, 1e6]"),
    ],
)
def test_a_bad_max_rmse_exits_2_and_writes_nothing(tmp_path: Path, capsys, text: str, says: str) -> None:
    out = tmp_path / "out"
    assert main(["tune", *SHORT, "--trials", "2", "--max-rmse", text, "--out", str(out)]) == 2
    assert says in capsys.readouterr().err and not out.exists()


def test_the_point_offered_first_is_the_lowest_transmission_at_or_below_the_starts_rmse() -> None:
    objs = tune.parse_objectives("transmission,rmse")
    front = [
        {"number": 7, "transmission": 2.0, "rmse": 0.5},  # cheapest, but tracks worse than the start
        {"number": 3, "transmission": 5.0, "rmse": 0.11},
        {"number": 9, "transmission": 8.0, "rmse": 0.09},
    ]
    assert tune.first_choice(front, {"transmission": 12.0, "rmse": 0.117, "error": ""}, objs) == 3
    assert tune.first_choice(front, {"transmission": 12.0, "rmse": 0.05, "error": ""}, objs) == 9  # none below: the best rmse
    assert tune.first_choice(front, None, objs) == 7
    assert tune.first_choice([], None, objs) is None
    iet = tune.parse_objectives("iet,rmse")  # a maximized first objective: the largest at or below the start's rmse
    pts = [
        {"number": 1, "iet": 0.004, "rmse": 0.2},
        {"number": 2, "iet": 0.003, "rmse": 0.1},
        {"number": 4, "iet": 0.001, "rmse": 0.05},
    ]
    assert tune.first_choice(pts, {"iet": 0.001, "rmse": 0.1, "error": ""}, iet) == 2


def test_the_front_lists_identical_settings_once_and_the_summary_has_units_and_importances(tmp_path: Path) -> None:
    import optuna
    from optuna.distributions import FloatDistribution

    cfg = _cfg(tmp_path, "dup")
    cfg.space = [tune.Dim("trigger.alpha", "float", 0.001, 0.5, True)]
    study = optuna.create_study(directions=["minimize", "minimize"])
    dist = {"trigger.alpha": FloatDistribution(0.001, 0.5, log=True)}
    ok = dict.fromkeys(tune.CONSTRAINTS, 0.0)
    pts = [(0.03, (12.0, 0.11)), (0.1, (6.0, 0.2)), (0.1, (6.0, 0.2)), (0.3, (3.0, 0.6)), (0.2, (1.0, 9.0)), (0.05, (7.0, 0.1))]
    for i, (a, v) in enumerate(pts):
        cons = {**ok, "rmse_over_cap": 8.0} if v[1] > 1 else ok  # the last: over a cap of 1 deg
        study.add_trial(
            optuna.trial.create_trial(params={"trigger.alpha": a}, distributions=dist, values=list(v), constraints=cons,
                                      user_attrs={"start": True} if i == 0 else {})
        )  # fmt: skip
    rows, front, start = tune.collect(cfg, study)
    assert [r["number"] for r in front] == [3, 1, 5]  # trial 2 is trial 1 again: listed once; trial 4 is over the cap
    assert rows[2]["pareto"] and not rows[4]["feasible"] and not rows[0]["pareto"]  # trial 5 dominates the start
    summ = tune.summary(tune.TuneResult(cfg, study, rows, front, start))
    assert summ["selected"] == 5  # the lowest transmission at or below the start's 0.11 deg (not #3 at 0.6 deg)
    assert summ["units"] == {"transmission": "%", "rmse": "deg"}
    assert summ["max_rmse"] is None and summ["max_rmse_text"] == "no error cap"
    assert not summ["noise"] and "measured on the robot" in summ["paper_note"]  # fr3: the paper's point is the robot's
    assert summ["rows"][4]["violated"] == ["rmse_over_cap"]
    imp = summ["importances"]
    assert set(imp) == {"front", "transmission", "rmse"} and imp["rmse"] == {"trigger.alpha": pytest.approx(1.0)}
    noisy = tune.scenario_of("noise", {"simulation": {"noise": {"dq_std": 0.02}}}, cfg.preset, cfg.space)
    assert tune.has_noise(cfg.preset, [noisy]) and not tune.has_noise(cfg.preset, [])
    cfg.scenarios = [noisy]
    assert tune.summary(tune.TuneResult(cfg, study, rows, front, start))["paper_note"] == ""  # a noisy study: no note


def test_the_plotly_front_shows_the_gains_on_hover_and_rings_the_loaded_point(tmp_path: Path) -> None:
    pytest.importorskip("plotly")
    cfg = _cfg(tmp_path, "fig", trials=6, population=4, jobs=1, max_rmse=tune.parse_max_rmse("10x"))
    res = tune.run_study(cfg)
    summ = {**tune.summary(res), "objectives": ["transmission", "rmse"]}
    n = summ["front"][0]["number"]
    fig = tune.front_plotly(summ, loaded=n)
    names = [t.name for t in fig.data]
    assert any(x.startswith("Pareto front") for x in names) and f"loaded: #{n}" in names and "starting point" in names
    front = next(t for t in fig.data if t.name.startswith("Pareto front"))
    assert list(front.x) == sorted(front.x) and len(front.x) == len(summ["front"])
    hover = front.text[0]
    assert "%" in hover and "deg" in hover and "alpha " in hover and "h " in hover and "ms" in hover and "K x " in hover
    assert "the paper (robot, with noise)" in names  # fr3 without noise: the paper's point says where it was measured
    cap = [s for s in fig.layout.shapes if s.y0 == s.y1]
    assert cap and cap[0].y0 == pytest.approx(summ["max_rmse"])  # the cap drawn where it is


def test_a_round_recomputes_the_importances_only_when_they_are_ten_times_their_cost_old(monkeypatch) -> None:
    import time

    from server.studies.tune import job as job_mod

    calls = []

    def fake_summary(result, *, with_importances=True):
        calls.append(with_importances)
        if with_importances:
            time.sleep(0.1)  # their cost: the next are due 1 s later
        return {"importances": {"front": {"trigger.alpha": float(len(calls))}} if with_importances else None}

    monkeypatch.setattr(job_mod, "summary", fake_summary)
    rounds = job_mod._Rounds()
    got = [rounds.summary(None)["importances"] for _ in range(3)]
    assert calls == [True, False, False]  # the rounds right after report the last ones
    assert got == [{"front": {"trigger.alpha": 1.0}}] * 3
    time.sleep(1.1)
    assert rounds.summary(None)["importances"] == {"front": {"trigger.alpha": 4.0}} and calls[-1] is True
