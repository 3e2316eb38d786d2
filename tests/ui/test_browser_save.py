"""Saving the run you look at, in a real browser (issue 21, parts 1 and 5): Debian's Chromium driven by Playwright.

A short run of a study point of ``fr3_paper_h1`` ends and holds; alpha is then
changed and not run. The page's note under Save preset names ``trigger.alpha``
with both values, the save warns, and the saved file names the shipped preset
and every changed field. In the Runs tab, "Export this run's YAML" downloads
the run's own settings, which ``petc simulate`` runs to the run's metrics, and
"Use these settings" brings the run's settings back (the warning goes). Resume
on the finished run says it is finished and starts no run.

Skipped when ``/usr/bin/chromium`` or playwright is missing, unless ``PETC_REQUIRE_BROWSER=1``.
"""

from __future__ import annotations

import json
import math
import re

import pytest

from server.cli import main
from server.schema import load_preset, preset_from_dict, preset_from_yaml
from server.schema.store import UserPresets

from ._page import click as _click
from ._page import select_tab as _tab

_SLOW_MS = 120_000  # a shared, loaded machine renders the page in software: generous timeouts


def _point():
    data = load_preset("fr3_paper_h1").model_dump(mode="json")
    data["name"] = "fr3_paper_h1_t226"
    data["trigger"]["alpha"] = 0.277
    data["controller"]["omega"] = 6.0
    data["simulation"]["duration"] = 0.5
    return preset_from_dict(data)


@pytest.fixture(scope="module")
def served(serve_page):
    return serve_page(_point(), rerun=False, speed=math.inf, viewport=(1440, 1000))


def _text_box(page, label: str):
    """The input of the page's text field labelled ``label``."""
    lab = page.locator("label").filter(has_text=re.compile(f"^{re.escape(label)}$"))
    lab.first.wait_for(timeout=_SLOW_MS)
    return lab.first.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]").locator("input").first


def test_the_save_warning_names_the_fields_the_run_on_screen_did_not_run(served, wait_for):
    page, api = served.page, served.api()
    wait_for(lambda: api.get("/api/runs").json()["runs"], timeout=120.0, what="run 0 to end and be kept")
    note = page.get_by_text("Save preset and Export YAML write the configured settings", exact=False)
    note.first.wait_for(timeout=_SLOW_MS)
    assert "those of run 0 on screen" in note.first.inner_text()
    assert api.patch("/api/params", json={"trigger": {"alpha": 0.05}}).status_code == 200  # typed, not run
    warning = page.get_by_text("not those of run 0 on screen", exact=False)
    warning.first.wait_for(timeout=_SLOW_MS)
    text = warning.first.inner_text()
    assert "trigger.alpha (0.05; the run: 0.277)" in text and "Reset" in text
    box = _text_box(page, "save as")
    box.scroll_into_view_if_needed()
    box.fill("fast")
    _click(page.get_by_role("button", name="Save preset"))
    wait_for(lambda: (served.presets_dir / "fast.yaml").is_file(), 30.0, "the save")
    page.get_by_text("not run 0's on screen: they differ in trigger.alpha", exact=False).first.wait_for(timeout=_SLOW_MS)
    saved = UserPresets(served.presets_dir).load("fast")
    assert saved.trigger.alpha == 0.05
    assert saved.description == (
        "derived from fr3_paper_h1 (via study point #226), changed: controller.omega, simulation.duration, trigger.alpha"
    )
    served.screenshot("save_warning")
    assert not served.errors, served.errors


def test_resume_of_the_finished_run_says_it_is_finished(served, wait_for):
    page, api = served.page, served.api()
    served.close_notifications()
    _click(page.get_by_role("button", name="Resume"))
    page.get_by_text("Run 0 is finished", exact=False).first.wait_for(timeout=_SLOW_MS)
    state = api.get("/api/state").json()
    assert state["run_id"] == 0 and state["done"]


def test_the_runs_tab_exports_the_runs_yaml_and_uses_its_settings(served, wait_for, tmp_path, capsys):
    page, api = served.page, served.api()
    served.close_notifications()
    _tab(page, "Runs")
    page.get_by_text("petc simulate on its YAML reproduces its metrics", exact=False).first.wait_for(timeout=_SLOW_MS)
    with page.expect_download(timeout=_SLOW_MS) as dl:
        _click(page.get_by_role("button", name="Export this run's YAML"))
    download = dl.value
    assert download.suggested_filename == "fr3_paper_h1_t226_run0.yaml"
    path = tmp_path / download.suggested_filename
    download.save_as(path)
    preset = preset_from_yaml(path.read_text())
    assert preset.trigger.alpha == 0.277  # the run's, not the configured 0.05
    assert preset.description.startswith("derived from fr3_paper_h1 (via study point #226), changed: ")
    capsys.readouterr()
    assert main(["simulate", "--preset", str(path), "--json"]) == 0
    ours = json.loads(capsys.readouterr().out)
    (run,) = api.get("/api/runs").json()["runs"]
    for key in ("transmission_pct", "events", "samples", "rmse_q_deg", "iet_min_s", "max_xi_over_omega"):
        assert ours[key] == run["metrics"][key], key
    _click(page.get_by_role("button", name="Use these settings"))
    wait_for(lambda: api.get("/api/params").json()["trigger"]["alpha"] == 0.277, 60.0, "run 0's settings back")
    wait_for(lambda: api.get("/api/state").json()["run_id"] == 1, 60.0, "a new run of them")
    page.get_by_text("those of run 1 on screen", exact=False).first.wait_for(timeout=_SLOW_MS)
    served.screenshot("runs_settings")
    assert not served.errors, served.errors


def test_export_ros2_and_python_download_what_petc_simulate_reads_back_and_a_bad_node_is_refused(served, tmp_path):
    page, api = served.page, served.api()
    served.close_notifications()
    configured = api.get("/api/params").json()
    # A bad node name: refused by name, nothing downloaded.
    box = _text_box(page, "ROS 2 node")
    box.scroll_into_view_if_needed()
    box.fill("9lives")
    box.press("Enter")
    _click(page.get_by_role("button", name="Export ROS 2"))
    page.get_by_text("ROS 2 node: '9lives' is not a ROS 2 node name: it starts with a digit", exact=False).first.wait_for(
        timeout=_SLOW_MS
    )
    box.fill("arm_gains")
    box.press("Enter")
    with page.expect_download(timeout=_SLOW_MS) as dl:
        _click(page.get_by_role("button", name="Export ROS 2"))
    ros2 = tmp_path / dl.value.suggested_filename
    dl.value.save_as(ros2)
    with page.expect_download(timeout=_SLOW_MS) as dl:
        _click(page.get_by_role("button", name="Export Python"))
    py = tmp_path / dl.value.suggested_filename
    dl.value.save_as(py)
    assert ros2.name.endswith(".ros2.yaml") and py.suffix == ".py"
    import yaml

    doc = yaml.safe_load(ros2.read_text())
    assert list(doc) == ["arm_gains"] and doc["arm_gains"]["ros__parameters"]["trigger.alpha"] == configured["trigger"]["alpha"]
    for path in (ros2, py):  # both read back to the configured settings (petc simulate --preset FILE)
        back = load_preset(str(path)).resolved()
        for section in ("controller", "trigger", "limits", "plant", "reference", "simulation"):
            assert back[section] == configured[section], (path.name, section)
    assert not served.errors, served.errors
