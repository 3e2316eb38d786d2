"""The engineer's whole path in a real browser (issue 21's closing test): Debian's Chromium driven by Playwright.

As a user would, by clicking the page: load ``fr3_paper_h1`` from the
Presets panel and let its run end, pin it as A in the Runs tab, start a
study of 60 trials with an error cap in the Tune tab (5 s runs: past T = 4 s,
where the objectives are measured), load the point offered first, change
omega and Reset, export that run's YAML from the Runs tab, and run
``petc simulate`` on the file (the CLI, in a subprocess): it reproduces the
run's metrics as ``GET /api/runs`` kept them. Save preset then writes a
description naming every field that differs from ``fr3_paper_h1``, as a diff
of the two resolved presets (computed here, not by the project) has them.

Skipped when ``/usr/bin/chromium`` or playwright is missing, unless
``PETC_REQUIRE_BROWSER=1``. The screenshots ``out/e2e/engineer_tune.png`` and
``out/e2e/engineer_runs.png`` are for a person to look at (``docs/img/tune.png``
and ``docs/img/ab.png`` are taken from them).
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from server.schema import load_preset, preset_from_yaml

from ._page import click as _click
from ._page import select_tab as _tab

_SLOW_MS = 120_000  # a shared, loaded machine renders the page in software: generous timeouts
_TRIALS = 60
_RUN_S = 5.0  # each trial's (and so the loaded point's) run length: past T = 4 s
_OMEGA = 7.5  # the gain changed by hand after loading the point
_SHOT_H = 1350  # px: the pictures' height (1440 px wide, as the page is read)
_METRICS = ("transmission_pct", "events", "samples", "rmse_q_deg", "rmse_dq_deg_s", "iet_min_s", "max_xi_over_omega")


def _row_input(page, label: str, nth: int = 0):
    """The input of the ``nth`` visible GUI row whose label reads ``label`` (units in brackets and a ⟲ may follow)."""
    pattern = re.compile(rf"^{re.escape(label)}(\s*\[.*\])?(\s*⟲)?\s*$")
    lab = page.locator("label:visible").filter(has_text=pattern).nth(nth)
    lab.wait_for(timeout=_SLOW_MS)
    return lab.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]").locator("input:not([type=hidden])").first


def _choose(page, label: str, option: str) -> None:
    """Pick ``option`` in the dropdown labelled ``label`` (open it, click the option)."""
    _row_input(page, label).click(timeout=_SLOW_MS, no_wait_after=True, force=True)
    page.get_by_role("option", name=option, exact=True).click(timeout=_SLOW_MS, no_wait_after=True, force=True)


def _fill(page, label: str, text: str) -> None:
    box = _row_input(page, label)
    box.fill(text, timeout=_SLOW_MS)
    box.press("Enter")


def _leaves(data: Any, prefix: str = "") -> dict[str, Any]:
    """``{"a.b": value}`` of a nested mapping; a list is one value (a per-joint field is one setting)."""
    if not isinstance(data, dict):
        return {prefix: data}
    out: dict[str, Any] = {}
    for k, v in data.items():
        out.update(_leaves(v, f"{prefix}.{k}" if prefix else str(k)))
    return out


def _differing(a: dict[str, Any], b: dict[str, Any]) -> set[str]:
    """The settings paths whose values differ between two resolved presets (name, description, paper aside)."""
    la, lb = _leaves(a), _leaves(b)
    return {
        p for p in la.keys() | lb.keys() if p.split(".")[0] not in ("name", "description", "paper") and la.get(p) != lb.get(p)
    }


def _kept(api, run_id: int) -> dict[str, Any] | None:
    return next((r for r in api.get("/api/runs").json()["runs"] if r["run_id"] == run_id), None)


def test_the_engineers_path_from_the_paper_preset_to_a_reproducible_yaml(serve_page, wait_for, tmp_path) -> None:
    t0 = time.monotonic()
    served = serve_page(
        load_preset("iiwa14_hold", ["simulation.duration=0.2"]),
        rerun=False,
        speed=math.inf,
        tune_dir=tmp_path / "tune",
        viewport=(1440, 1000),
    )
    page, api = served.page, served.api()
    server = served.server

    # 1. Load fr3_paper_h1 from the Presets panel; its 12 s run ends and is kept; pin it as A in the Runs tab.
    _choose(page, "preset", "fr3_paper_h1")
    _click(page.get_by_role("button", name="Load preset"))
    wait_for(lambda: api.get("/api/params").json()["name"] == "fr3_paper_h1", 60.0, "fr3_paper_h1 loaded")
    kept_a = wait_for(
        lambda: next((r for r in api.get("/api/runs").json()["runs"] if r["preset"] == "fr3_paper_h1"), None),
        300.0,
        "fr3_paper_h1's run to end and be kept",
    )
    run_a = kept_a["run_id"]
    assert run_a > 0 and kept_a["ended"] == "end"  # run 0: the preset the server started with
    served.close_notifications()
    _tab(page, "Runs")
    _choose(page, "run", f"run {run_a}")
    _click(page.get_by_role("button", name="Pin as A"))
    wait_for(lambda: (p := api.get("/api/pin").json()["pinned"]) and p["run_id"] == run_a, 60.0, "fr3_paper_h1 pinned as A")

    # 2. A study of 60 trials of 5 s, every default field searched, an error cap of 0.5 deg.
    _tab(page, "Tune")
    panel = server._ui.tune
    _fill(page, "trials", str(_TRIALS))
    _fill(page, "run length", f"{_RUN_S:g}")
    _fill(page, "max RMSE", "0.5")
    wait_for(
        lambda: (panel.trials.value, panel.duration.value, panel.max_rmse.value) == (_TRIALS, _RUN_S, "0.5"),
        30.0,
        "the study's boxes read",
    )
    _click(page.get_by_role("button", name="Start study"))
    wait_for(lambda: api.get("/api/tune").json()["state"] == "running", 60.0, "the study started")
    st = wait_for(lambda: (s := api.get("/api/tune").json())["state"] == "done" and s, 900.0, "the study done")
    assert st["total"] == _TRIALS and st["max_rmse"] == 0.5 and st["front"], st
    trials = api.get("/api/tune/trials").json()
    assert len(trials) == _TRIALS and all(t["rmse"] <= 0.5 for t in trials if t["feasible"])
    t_study = time.monotonic()

    # 3. Load the point offered first: A stays the user's pin.
    wait_for(lambda: not panel.load_btn.disabled, 60.0, "the Load button enabled")
    chosen = st["selected"]
    assert panel.point.value.startswith(f"#{chosen} ")
    served.close_notifications()
    _click(page.get_by_role("button", name="Load point (pins this run as A)"))
    wait_for(lambda: api.get("/api/params").json()["name"] == f"fr3_paper_h1_t{chosen}", 60.0, "the point loaded")
    assert api.get("/api/pin").json()["pinned"]["run_id"] == run_a, "the user's pin of fr3_paper_h1 stays A"
    point = api.get("/api/params").json()
    assert point["simulation"]["duration"] == _RUN_S

    # 4. Change one gain by hand (omega, in the Controller's slider box) and Reset: a run of exactly that.
    box = _row_input(page, "omega")
    box.fill(f"{_OMEGA:g}", timeout=_SLOW_MS)
    wait_for(lambda: api.get("/api/params").json()["controller"]["omega"] == _OMEGA, 60.0, "omega typed")
    run_b = api.get("/api/state").json()["run_id"] + 1
    _click(page.get_by_role("button", name="Reset", exact=True))
    wait_for(lambda: _kept(api, run_b), 300.0, f"run {run_b} (omega changed) to end and be kept")
    kept = _kept(api, run_b)
    assert kept["ended"] == "end" and kept["reproducible"], kept

    # 5. The Runs tab: the A/B table, then "Export this run's YAML" for that run.
    _tab(page, "Runs")
    body = page.locator("body")
    wait_for(lambda: f"A: run {run_a} (fr3_paper_h1)" in body.inner_text().replace("**", ""), 60.0, "A in the A/B table")
    wait_for(lambda: f"B: run {run_b}" in body.inner_text().replace("**", ""), 60.0, "B in the A/B table")
    _choose(page, "run", f"run {run_b}")
    served.close_notifications()
    page.set_viewport_size({"width": 1440, "height": _SHOT_H})  # the picture: the run's summary and the A/B table
    time.sleep(1.0)
    served.screenshot("engineer_runs")
    page.set_viewport_size({"width": 1440, "height": 1000})
    with page.expect_download(timeout=_SLOW_MS) as dl:
        _click(page.get_by_role("button", name="Export this run's YAML"))
    download = dl.value
    path = tmp_path / download.suggested_filename
    download.save_as(path)
    assert path.name == f"fr3_paper_h1_t{chosen}_run{run_b}.yaml"
    exported = preset_from_yaml(path.read_text())
    assert exported.controller.omega == _OMEGA

    # 6. petc simulate on the file, as a user runs it: the run's metrics, exactly.
    out = subprocess.run(
        [str(Path(sys.executable).parent / "petc"), "simulate", "--preset", str(path), "--json"],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    ours = json.loads(out.stdout)
    for key in _METRICS:
        assert ours[key] == kept["metrics"][key], (key, ours[key], kept["metrics"][key])

    # 7. Save preset: its description names every field that differs from fr3_paper_h1.
    box = _row_input(page, "save as")
    box.scroll_into_view_if_needed()
    box.fill("engineer")
    _click(page.get_by_role("button", name="Save preset"))
    saved_path = served.presets_dir / "engineer.yaml"
    wait_for(saved_path.is_file, 30.0, "the save")
    saved = preset_from_yaml(saved_path.read_text())
    want = _differing(load_preset("fr3_paper_h1").resolved(), saved.resolved())
    assert "controller.omega" in want and "simulation.duration" in want
    head, _, listed = saved.description.partition(", changed: ")
    assert head == f"derived from fr3_paper_h1 (via study point #{chosen})", saved.description
    assert set(listed.split(", ")) == want, (listed, sorted(want))
    assert yaml.safe_load(saved_path.read_text())["controller"]["omega"] == _OMEGA

    # The Tune tab's picture: the front with the loaded point ringed, the list and the note beside it.
    _tab(page, "Tune")
    page.set_viewport_size({"width": 1440, "height": _SHOT_H})
    plot = page.locator(".js-plotly-plot")
    plot.scroll_into_view_if_needed(timeout=_SLOW_MS)
    served.close_notifications()
    time.sleep(1.0)
    served.screenshot("engineer_tune")
    assert not served.errors, served.errors
    print(f"\nthe walk: {time.monotonic() - t0:.0f} s, the study {t_study - t0:.0f} s into it")
