"""The repository as a whole: what it may refer to, and how its packages stand in layers.

- No tracked text file cites the interpretation notes that are not part of the
  repository (by name or section), a sibling ``shared`` folder, or an absolute
  path of a development machine: the paper is cited by its labels, and
  ``docs/paper-map.md`` / ``docs/design.md`` hold what such notes said.
- The packages stand in layers (``docs/design.md``, "Layers"): each module imports
  only its own layer or those below it, ``controller/`` imports no simulator,
  GUI, web or robotics library, and ``server/`` keeps only ``__init__.py`` and
  the ``cli`` package at its top.
"""

from __future__ import annotations

import ast
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _tracked() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [ROOT / p for p in out.decode().split("\0") if p]


def _text(path: Path) -> str | None:
    """The file's text, or None for a binary (a NUL byte in its first 8 kB) or missing file."""
    try:
        raw = path.read_bytes()
    except OSError:
        return None
    if b"\0" in raw[:8192]:
        return None
    return raw.decode("utf-8", errors="replace")


# Built from pieces so that this file does not match itself.
_NOTES = "SP" + "EC"
_BASE = "BASE" + "LINES"
FORBIDDEN = {
    "interpretation notes by name or section": re.compile(rf"\b{_NOTES}\b(?:\.md)?|\b{_NOTES}(?=\s*(?:§|\d|section))"),
    # the name as a document or with a section; not the schema's ``BASELINES`` dict of comparison controllers
    "comparison notes by name or section": re.compile(
        rf"\b{_BASE}\.md\b|\bshared {_BASE}\b|\b{_BASE}\s+(?:§|sections?\b|\d|tags?\b|says?\b|marks?\b)"
    ),
    "a sibling shared folder": re.compile(
        r"\.\./" + "shared\\b|(?<![\\w.-])shared/(?:" + _BASE + "|" + _NOTES + r"|NOTES|STYLE|paper/)"
    ),
    "an absolute development path": re.compile(r"(?<![\w.~:/-])/(?:work|home|root|Users)/"),
}
"""Case-sensitive on purpose: "specific", "spec:" (a mapping) or "baseline" are ordinary words."""


def test_patterns_flag_citations_and_spare_ordinary_words():
    hits = [
        f"as {_NOTES} §6.2 says",
        f"({_NOTES} 6A)",
        f"{_NOTES} 7, items 3-5",
        f"{_NOTES}.md",
        f"{_BASE}.md 4.1",
        f"{_BASE} 2.2(a)",
        f"shared {_BASE}.md",
        f"(what {_BASE} tags [GUESS])",
        "../" + "shared/robot_facts.yaml",
        "/" + "work/shared/paper",
        "/" + "home/alice/x",
        "/" + "Users/bob",
        "/" + "root/.cache",
    ]
    spared = [
        _NOTES + "IFIC",
        "a spec: Mapping",
        "baselines/chen2023.py",
        "BASELINE_KINDS",
        f"{_BASE}[kind]",
        f"{_BASE} = {{",
        f"from server.schema import {_BASE}, label_of",
        f'"{_BASE}",',
        f"{_BASE}.items()",
        "https://example.org/home/index",
        "shared by all joints",
        "~/" + "work/x",
        "server/engine/models",
    ]
    for s in hits:
        assert any(p.search(s) for p in FORBIDDEN.values()), s
    for s in spared:
        assert not any(p.search(s) for p in FORBIDDEN.values()), s


def test_no_file_refers_outside_the_repository():
    found = []
    for path in _tracked():
        text = _text(path)
        if text is None:
            continue
        for n, line in enumerate(text.splitlines(), 1):
            for what, pat in FORBIDDEN.items():
                if pat.search(line):
                    found.append(f"{path.relative_to(ROOT)}:{n}: {what}: {line.strip()[:100]}")
    assert not found, "\n".join(found)


# -- layers -------------------------------------------------------------------------------------------

LAYERS = {
    "controller": 0,
    "server.schema": 1,
    "server.engine": 2,
    "server.studies": 3,
    "server.robot": 3,
    "server.live": 4,
    "ui": 5,
    "server.cli": 5,
}
"""controller < schema < engine < studies < live backend < ui and cli (docs/design.md)."""

PACKAGES = ("controller", "server", "ui")
FORBIDDEN_IN_CONTROLLER = ("mujoco", "viser", "fastapi", "rerun", "pinocchio")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _layer(module: str) -> int | None:
    best = None
    for prefix, level in LAYERS.items():
        if module == prefix or module.startswith(prefix + "."):
            if best is None or len(prefix) > len(best[0]):
                best = (prefix, level)
    return None if best is None else best[1]


def _modules() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def _imports(path: Path) -> list[str]:
    """Every module ``path`` imports, at any depth (lazy and TYPE_CHECKING imports included), absolute."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    here = _module_name(path).split(".")
    package = here if path.name == "__init__.py" else here[:-1]
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
                names += [mod] if node.module else [f"{mod}.{a.name}" for a in node.names]
            elif node.module:
                names.append(node.module)
    return names


def test_every_module_has_a_layer():
    missing = [str(p.relative_to(ROOT)) for p in _modules() if _layer(_module_name(p)) is None and p.parent != ROOT / "server"]
    assert not missing, f"modules outside every layer: {missing}"


def test_modules_import_only_their_layer_or_below():
    bad = []
    for path in _modules():
        me = _module_name(path)
        mine = _layer(me)
        if mine is None:  # server/__init__.py: the package file imports nothing of the project
            mine = -1
        for name in _imports(path):
            theirs = _layer(name)
            if name == "server":
                theirs = -1
            if theirs is not None and theirs > mine:
                bad.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not bad, "\n".join(bad)


def test_controller_imports_no_simulator_gui_web_or_robotics_library():
    bad = []
    for path in sorted((ROOT / "controller").rglob("*.py")):
        for name in _imports(path):
            if name.split(".")[0] in FORBIDDEN_IN_CONTROLLER:
                bad.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not bad, "\n".join(bad)


def test_server_top_holds_only_the_package_file_and_the_cli():
    entries = [p for p in (ROOT / "server").iterdir() if not p.name.startswith(".") and p.name != "__pycache__"]
    top = sorted(p.name for p in entries if p.is_file() and p.suffix != ".pyc")
    assert top == ["__init__.py"]
    subs = sorted(p.name for p in entries if p.is_dir())
    assert subs == ["cli", "engine", "live", "robot", "schema", "studies"]
