"""Loading presets: shipped ones by name, files, YAML text, uploads and plain data.

Besides a preset's YAML, a file may be what ``petc export`` writes: a ROS 2
parameter file (YAML whose one top-level key maps to ``{ros__parameters:
{...}}``, read by :func:`server.schema.export.ros2_data`) or a Python dict
literal in a ``.py`` file (:func:`server.schema.export.python_data`).

Every function here returns a validated :class:`~server.schema.preset.Preset`
or raises :class:`~server.schema.errors.PresetError`, one problem per line.
"""

from __future__ import annotations

import difflib
import importlib.resources
import os
import stat
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pydantic import ValidationError

try:  # Python >= 3.11
    from importlib.resources.abc import Traversable
except ImportError:  # pragma: no cover - Python 3.10
    from importlib.abc import Traversable

from server.schema.errors import PresetError, problem_lines
from server.schema.export import is_ros2, python_data, ros2_data
from server.schema.fields import show_value
from server.schema.overrides import apply_for
from server.schema.preset import Preset
from server.schema.yaml_io import MAX_YAML_BYTES, check_structure, parse_yaml, too_big

__all__ = [
    "shipped_dir",
    "list_presets",
    "load_preset",
    "preset_from_dict",
    "preset_from_yaml",
    "preset_from_upload",
    "preset_from_file",
    "looks_like_path",
]


def shipped_dir() -> Traversable:
    """The installed ``presets`` package, where the shipped ``*.yaml`` files are."""
    return importlib.resources.files("presets")


def _shipped() -> dict[str, Traversable]:
    return {e.name[: -len(".yaml")]: e for e in shipped_dir().iterdir() if e.name.endswith(".yaml") and e.is_file()}


_descriptions: dict[str, tuple[tuple[int, int, int], str]] = {}  # file -> (its stat key, its description)
_descriptions_lock = threading.Lock()


def list_presets() -> list[tuple[str, str]]:
    """(name, description) of every shipped preset, sorted by name.

    A file on disk is parsed once, again only when its inode, modification time or size changes
    (``GET /api/presets`` lists them at every call).
    """
    return sorted((name, _description(entry)) for name, entry in _shipped().items())


def _description(entry: Traversable) -> str:
    """A shipped preset's ``description``, from the cache while its file is unchanged."""
    key = None
    if isinstance(entry, os.PathLike):  # not inside a zip
        st = os.stat(entry)
        key = (st.st_ino, st.st_mtime_ns, st.st_size)
        with _descriptions_lock:
            hit = _descriptions.get(os.fspath(entry))
        if hit is not None and hit[0] == key:
            return hit[1]
    data = parse_yaml(entry.read_text(encoding="utf-8"), f"presets/{entry.name}")
    desc = str((data.get("description", "") if isinstance(data, Mapping) else "") or "")
    if key is not None:
        with _descriptions_lock:
            _descriptions[os.fspath(entry)] = (key, desc)
    return desc


def preset_from_dict(data: Mapping[str, Any], *, source: str = "<dict>") -> Preset:
    """Validate plain data (as read from YAML or a REST body) into a :class:`Preset`.

    The data is first checked, without recursion, against :data:`MAX_DEPTH`
    and :data:`MAX_NODES` (and for string keys), so that a hostile body
    (10 000 levels deep, a million items, a cycle) is refused in one line
    before pydantic walks it.

    Raises:
        PresetError: one line per problem, naming the key path, the value and what is allowed.
    """
    check_structure(data, source)
    if not isinstance(data, Mapping):
        msg = f"{source}: a preset must be a mapping of sections (name, description, plant, controller, ...), got {show_value(data)}"
        raise PresetError.one(msg, source=source)
    try:
        return Preset.model_validate(dict(data))
    except ValidationError as e:
        raise PresetError.of_problems(source, problem_lines(e, Preset)) from None


def preset_from_yaml(text: str, *, source: str = "<yaml>", overrides: Sequence[str] = ()) -> Preset:
    """Parse YAML text (a preset, or a ROS 2 parameter file of one), apply ``overrides`` (see :func:`apply_overrides`), validate.

    ``text`` must be a ``str`` of at most :data:`MAX_YAML_BYTES` (UTF-8); bytes
    are refused (use :func:`preset_from_upload`, which decodes them strictly).
    Parsing is ``yaml.SafeLoader`` with more refused: anchors and aliases, tags
    other than the core ``!!str !!int !!float !!bool !!null !!seq !!map``,
    duplicate or non-string keys, nesting beyond :data:`MAX_DEPTH`, more than
    :data:`MAX_NODES` values.

    Raises:
        PresetError: one line for an input refused before validation
            (``<source>:<line>:<column>: <what>; <the limit>``), else one per problem.
    """
    data = parse_yaml(text, source)
    if data is None:
        msg = f"{source}: is empty; a preset is a mapping of sections (name, description, plant, controller, ...)"
        raise PresetError.one(msg, source=source)
    if is_ros2(data):
        data = ros2_data(data, source)
    return _preset_from_data(data, source, overrides)


def _preset_from_data(data: Any, source: str, overrides: Sequence[str]) -> Preset:
    """Parsed file data (a preset's YAML, a ROS 2 file's or a ``.py`` literal's), ``overrides`` applied, validated."""
    if not isinstance(data, Mapping):
        return preset_from_dict(data, source=source)  # raises with the type
    return preset_from_dict(apply_for(data, overrides, source), source=source)


def _decode(data: bytes, source: str) -> str:
    # UTF-16/32 put a NUL byte next to every ASCII character: catch them (BOM or not) by name.
    if data[:2] in (b"\xff\xfe", b"\xfe\xff") or (len(data) >= 2 and b"\x00" in data[:4]):
        msg = f"{source}: looks like UTF-16/UTF-32 text or binary data (NUL bytes at the start); save the preset as UTF-8"
        raise PresetError.one(msg, source=source)
    try:
        return data.decode("utf-8", "strict")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        col = e.start - (data.rfind(b"\n", 0, e.start) + 1) + 1
        msg = (
            f"{source}:{line}:{col}: not UTF-8 text: byte 0x{data[e.start]:02x} at offset {e.start} ({e.reason}); "
            "a preset is a UTF-8 YAML file"
        )
        raise PresetError.one(msg, source=source) from None


def preset_from_upload(data: bytes, *, source: str = "<upload>", overrides: Sequence[str] = ()) -> Preset:
    """Validate an uploaded preset file (its raw bytes, as a browser sends them).

    The size is checked before anything else (:data:`MAX_YAML_BYTES`), then
    the bytes are decoded as UTF-8, strictly (a UTF-8 byte-order mark is
    fine; UTF-16, Latin-1 or binary data are refused), then parsed as
    :func:`preset_from_yaml` does.

    Args:
        data: The file's bytes (``bytes``, ``bytearray`` or ``memoryview``).
        source: The name shown in messages, e.g. the uploaded file's name.
        overrides: As for :func:`preset_from_yaml`.

    Raises:
        PresetError: too large, not UTF-8, malformed or refused YAML, invalid preset.
    """
    if isinstance(data, memoryview):
        data = data.tobytes()
    if not isinstance(data, (bytes, bytearray)):
        msg = f"{source}: expected the uploaded file's bytes, got {type(data).__name__}"
        raise PresetError.one(msg, source=source)
    if len(data) > MAX_YAML_BYTES:
        raise too_big(source, f"{len(data)} bytes")
    return preset_from_yaml(_decode(bytes(data), source), source=source, overrides=overrides)


def _read_bounded(path: Path, source: str) -> bytes:
    """The bytes of a regular file of at most :data:`MAX_YAML_BYTES`, never more read."""
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):
            msg = f"{source}: not a regular file"
            raise PresetError.one(msg, source=source)
        if st.st_size > MAX_YAML_BYTES:
            raise too_big(source, f"{st.st_size} bytes")
        # O_NONBLOCK: should the file be swapped for a FIFO after the stat, open must not wait for a writer.
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0))
        with os.fdopen(fd, "rb") as f:
            if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
                msg = f"{source}: not a regular file"
                raise PresetError.one(msg, source=source)
            data = f.read(MAX_YAML_BYTES + 1)
    except FileNotFoundError:
        msg = f"{source}: no such preset file"
        raise PresetError.one(msg, source=source) from None
    except OSError as e:
        msg = f"{source}: cannot read the file: {e.strerror or e}"
        raise PresetError.one(msg, source=source) from None
    if len(data) > MAX_YAML_BYTES:  # it grew after the stat
        raise too_big(source, f"more than {MAX_YAML_BYTES} bytes")
    return data


def preset_from_file(path: str | os.PathLike[str], *, overrides: Sequence[str] = ()) -> Preset:
    """Load a preset file: at most :data:`MAX_YAML_BYTES` are read, decoded as strict UTF-8.

    A ``.py`` file is a Python dict literal (``petc export --format python``), read with
    ``ast.literal_eval``; any other is YAML (a preset, or a ROS 2 parameter file of one).

    Args:
        path: The file. Only regular files are read (not FIFOs or devices).
        overrides: As for :func:`preset_from_yaml`.

    Raises:
        PresetError: missing, unreadable, too large, not UTF-8, or any problem
            :func:`preset_from_yaml` reports (``source`` is the path).
    """
    source = os.fspath(path)
    data = _read_bounded(Path(source), source)
    text = _decode(data, source)
    if source.endswith(".py"):
        return _preset_from_data(python_data(text, source), source, overrides)
    return preset_from_yaml(text, source=source, overrides=overrides)


def looks_like_path(s: str) -> bool:
    """Whether a preset argument names a file (a .yaml, .yml or .py suffix, or a folder) rather than a shipped preset."""
    return s.endswith((".yaml", ".yml", ".py")) or "/" in s or os.sep in s


def load_preset(name_or_path: str | os.PathLike[str], overrides: Sequence[str] = ()) -> Preset:
    """Load a shipped preset by name, or a file by path (:func:`preset_from_file`), then apply overrides and validate.

    Args:
        name_or_path: A shipped preset's name (see :func:`list_presets`) or a path.
        overrides: ``"key.path=value"`` strings, value parsed as YAML
            (``"trigger.alpha=0.01"``, ``"controller.K=[1,2,3,4,5,6,7]"``,
            ``"simulation.noise.dq_std=0.02"``), applied in order.

    Raises:
        PresetError: unknown name (lists the shipped presets), missing or
            malformed file (file, line, column), unknown override key path
            (lists the valid keys), or any invalid field.
    """
    shipped = _shipped()
    s = os.fspath(name_or_path)
    if isinstance(name_or_path, os.PathLike) or looks_like_path(s) or s not in shipped:
        path = Path(s)
        if path.is_file():
            return preset_from_file(path, overrides=overrides)
        if looks_like_path(s) or isinstance(name_or_path, os.PathLike):
            msg = f"{s}: no such preset file"
            raise PresetError.one(msg, source=s)
        names = sorted(shipped)
        hint = difflib.get_close_matches(s, names, n=1)
        msg = f"unknown preset {s!r}; available: {', '.join(names)} (or a path to a .yaml file)" + (
            f"; did you mean {hint[0]}?" if hint else ""
        )
        raise PresetError.one(msg, source=s)
    entry = shipped[s]
    source = f"presets/{entry.name}"
    data = parse_yaml(entry.read_text(encoding="utf-8"), source)
    if isinstance(data, Mapping) and data.get("name") != s:
        msg = f"name = {show_value(data.get('name'))}: must equal the file stem of a shipped preset; allowed: {s!r}"
        raise PresetError.of_problems(source, [msg])
    if not isinstance(data, Mapping):
        return preset_from_dict(data, source=source)
    return preset_from_dict(apply_for(data, overrides, source), source=source)
