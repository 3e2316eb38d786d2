"""petc tune resumed (server/studies/tune/study.py): a study stopped at any round, or extended to more
trials, draws exactly the trials of one run through, and keeps its population."""

from __future__ import annotations

import csv
import threading
from pathlib import Path

import pytest

from server.cli import main
from server.schema import load_preset
from server.studies import tune
from server.studies.tune.study import SAMPLER_ATTR

# fr3 at 1 kHz, 5 s (T = 4 s): a trial is about 0.1 s of loop.
SHORT = ["--preset", "fr3_paper_h1", "--duration", "5"]
SPACE = (
    "trigger.alpha: [0.005, 0.2]\ntrigger.h: [0.001, 0.004]\ncontroller.K: [0.5, 2]\n"
    "trigger.beta0: fixed\ncontroller.rho: fixed\ncontroller.omega: fixed\ncontroller.gamma1: fixed\ncontroller.gamma2: fixed\n"
)


def _space(tmp_path: Path) -> Path:
    p = tmp_path / "space.yaml"
    p.write_text(SPACE)
    return p


def _cfg(tmp_path: Path, name: str, **kw) -> tune.TuneConfig:
    p = load_preset("fr3_paper_h1")
    kw.setdefault("trials", 12)
    kw.setdefault("population", 4)
    kw.setdefault("jobs", 1)
    space = tune.build_space(p, tune.load_space_file(_space(tmp_path)))
    return tune.TuneConfig(preset=p, space=space, out=tmp_path / name, duration=5.0, **kw)


def _key(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def _csv(path: Path) -> list[dict[str, str]]:
    return _key(list(csv.DictReader(path.open())))


@pytest.mark.parametrize(
    ("sampler", "stop_at"),
    [
        ("nsga2", 5),  # after the first round (the preset and four draws)
        ("nsga2", 7),  # inside the second round: two of its trials told, two cut short
        ("tpe", 7),
    ],
)
def test_a_study_stopped_at_a_round_resumes_as_one_run_through(tmp_path: Path, sampler: str, stop_at: int) -> None:
    whole = tune.run_study(_cfg(tmp_path, "whole", sampler=sampler))
    stop = threading.Event()

    def progress(done: int, total: int) -> None:
        if done >= stop_at:
            stop.set()

    first = tune.run_study(_cfg(tmp_path, "s", sampler=sampler), progress=progress, stop=stop)
    assert first.interrupted
    kept = sum(1 for r in first.rows if r["state"] == "COMPLETE")
    assert kept == stop_at
    again = tune.run_study(_cfg(tmp_path, "s", sampler=sampler))
    assert not again.interrupted and len(again.rows) == 12
    assert _key(again.rows) == _key(whole.rows)  # the same settings and results, in the same order
    assert again.trials_run == 12 - kept  # the stored trials of the resumed round are told, not run again
    if sampler == "nsga2":
        gens = [t.system_attrs.get("NSGAIISampler:generation") for t in again.study.trials]
        assert gens == [None, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2]
    # the state is stored at the start of each round: the last one starts at trial 9
    assert tune.open_study(_cfg(tmp_path, "s", sampler=sampler)).user_attrs[SAMPLER_ATTR]["at"] == 9


def test_a_sampler_state_of_another_optuna_is_not_used(tmp_path: Path) -> None:
    cfg = _cfg(tmp_path, "s", trials=5)
    tune.run_study(cfg)
    durable = tune.open_study(cfg)
    state = dict(durable.user_attrs[SAMPLER_ATTR], optuna="0.0.1")
    durable.set_user_attr(SAMPLER_ATTR, state)
    with pytest.warns(UserWarning, match="drawn with optuna 0.0.1"):
        again = tune.run_study(_cfg(tmp_path, "s", trials=9))
    assert sum(1 for r in again.rows if r["state"] == "COMPLETE") == 9 and again.trials_run == 4
    assert tune.open_study(cfg).user_attrs[SAMPLER_ATTR]["optuna"] != "0.0.1"  # stored anew at the next round


def test_a_short_study_extended_needs_no_population(tmp_path: Path, capsys) -> None:
    """`--trials 6`, then the same command with `--trials 12`: the study keeps its population (6, from the
    first command's trials) and ends with the trials of a `--trials 12 --population 6` run through."""
    space = str(_space(tmp_path))
    out, ref = tmp_path / "out", tmp_path / "ref"
    cmd = ["tune", *SHORT, "--jobs", "1", "--space", space, "--out", str(out)]
    assert main([*cmd, "--trials", "6"]) == 0
    assert "(population 6)" in capsys.readouterr().out
    assert main([*cmd, "--trials", "12"]) == 0
    text = capsys.readouterr().out
    assert "(population 6)" in text and "resumed: 6 trials stored" in text
    assert main(["tune", *SHORT, "--jobs", "1", "--space", space, "--out", str(ref), "--trials", "12", "--population", "6"]) == 0
    rows = _csv(out / "trials.csv")
    assert len(rows) == 12 and all(r["state"] == "COMPLETE" for r in rows)
    assert rows == _csv(ref / "trials.csv")
    capsys.readouterr()
    # another population on the stored study: refused, naming the flag and the study's own
    assert main([*cmd, "--trials", "12", "--population", "4"]) == 2
    err = capsys.readouterr().err
    assert "--population 4: the study in --storage" in err and "has population 6" in err and "Traceback" not in err
    assert main([*cmd, "--trials", "12", "--population", "6"]) == 0  # its own is fine
    assert _csv(out / "trials.csv") == rows


def test_an_explicit_population_is_kept_even_above_the_trials(tmp_path: Path) -> None:
    assert _cfg(tmp_path, "a", trials=4, population=8).batch == 8
    assert _cfg(tmp_path, "a", trials=4, population=None).batch == 4
    assert _cfg(tmp_path, "a", trials=100, population=None).batch == 40
