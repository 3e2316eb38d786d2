"""``petc export``: the gains out as a ROS 2 parameter file, a Python dict or YAML, and back into ``petc simulate``."""

from __future__ import annotations

import ast
import json
import subprocess
import sys

import pytest
import yaml

from server.cli import main
from server.schema import iter_fields, load_preset
from server.schema.paths import leaf_values


def run_cli(*args):
    """Run the CLI in a subprocess, as a user would (so a traceback would show)."""
    return subprocess.run([sys.executable, "-m", "server.cli", *args], capture_output=True, text=True, timeout=300)


def test_ros2_file_holds_every_gain(capsys):
    assert main(["export", "--preset", "fr3_paper_h1", "--format", "ros2", "--node", "petc_controller"]) == 0
    doc = yaml.safe_load(capsys.readouterr().out)
    params = doc["petc_controller"]["ros__parameters"]
    preset = load_preset("fr3_paper_h1")
    assert set(params) == {k for k, v in leaf_values(preset.resolved()).items() if v is not None}
    gains = [m.path for m in iter_fields() if m.path.split(".")[0] in ("controller", "trigger", "limits")]
    assert "controller.omega" in gains and "trigger.alpha" in gains and "limits.q_lo" in gains
    for path in gains:
        assert path in params, path
    assert params["controller.K"] == [340.0, 324.0, 128.0, 224.0, 196.0, 64.0, 64.0]
    for key, v in params.items():
        if isinstance(v, list):
            assert all(type(x) is float for x in v), key


def test_node_defaults_to_petc_controller_and_set_applies(capsys):
    assert main(["export", "--preset", "fr3_paper_h1", "--set", "trigger.alpha=0.05", "--format", "ros2"]) == 0
    doc = yaml.safe_load(capsys.readouterr().out)
    assert list(doc) == ["petc_controller"]
    assert doc["petc_controller"]["ros__parameters"]["trigger.alpha"] == 0.05


def test_python_and_yaml_formats(capsys):
    assert main(["export", "--preset", "iiwa14_paper", "--format", "python"]) == 0
    data = ast.literal_eval(capsys.readouterr().out)
    assert data == load_preset("iiwa14_paper").resolved()
    assert main(["export", "--preset", "iiwa14_paper", "--format", "yaml"]) == 0
    assert capsys.readouterr().out == load_preset("iiwa14_paper").to_yaml()


@pytest.mark.parametrize(("fmt", "name"), [("ros2", "gains.yaml"), ("python", "gains.py")])
def test_exported_file_runs_in_simulate(fmt, name, tmp_path, capsys):
    out = tmp_path / name
    assert main(["export", "--preset", "fr3_paper_h2", "--format", fmt, "--out", str(out)]) == 0
    assert load_preset(str(out)).resolved() == load_preset("fr3_paper_h2").resolved()
    capsys.readouterr()
    assert main(["simulate", "--preset", str(out), "--duration", "0.2", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["preset"] == "fr3_paper_h2" and d["samples"] == 200


def _ros2_file(tmp_path, **changes):
    doc = yaml.safe_load(run_cli("export", "--preset", "fr3_paper_h1", "--format", "ros2").stdout)
    doc["petc_controller"]["ros__parameters"].update(changes)
    path = tmp_path / "gains.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["--format", "ros2", "--node", "2fast"], ["argument --node", "starts with a digit"]),
        (["--format", "ros2", "--node", "my-node"], ["argument --node", "letter, digit or underscore"]),
        (["--format", "json"], ["argument --format", "invalid choice", "ros2"]),
        (["--format", "python", "--node", "n"], ["--node", "--format ros2"]),
        (["--format", "ros2", "--set", "trigger.alpha=2"], ["trigger.alpha = 2", "allowed"]),
    ],
)
def test_bad_flags_exit_2_and_write_nothing(args, needles, tmp_path):
    out = tmp_path / "out.yaml"
    r = run_cli("export", "--preset", "fr3_paper_h1", *args, "--out", str(out))
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and not out.exists() and r.stdout == ""
    for n in needles:
        assert n in r.stderr, (n, r.stderr)


@pytest.mark.parametrize(
    ("changes", "needles"),
    [
        ({"controller.omegaa": 5.0}, ["parameter controller.omegaa: unknown key", "did you mean omega?"]),
        ({"controller.omega": "fast"}, ["controller.omega = 'fast': must be a number"]),
        ({"trigger.mode": 3}, ["trigger.mode = 3"]),
    ],
)
def test_bad_ros2_file_exits_2_naming_file_and_parameter(changes, needles, tmp_path):
    path = _ros2_file(tmp_path, **changes)
    out = tmp_path / "out.py"
    for cmd in (["export", "--format", "python", "--out", str(out)], ["simulate", "--duration", "0.1"]):
        r = run_cli(cmd[0], "--preset", str(path), *cmd[1:])
        assert r.returncode == 2, r.stderr
        assert "Traceback" not in r.stderr and str(path) in r.stderr
        for n in needles:
            assert n in r.stderr, (n, r.stderr)
    assert not out.exists()
