"""Reading preset YAML safely, and writing it back.

Preset text comes from users and browsers, so it is bounded before it is
parsed (:data:`MAX_YAML_BYTES`), parsed by a hardened ``yaml.SafeLoader``
(no anchors or aliases, no tags beyond the JSON-compatible core, no duplicate
or non-string keys, at most :data:`MAX_DEPTH` levels and :data:`MAX_NODES`
values), and plain data from a REST body is held to the same limits
(:func:`check_structure`). Every refusal is one :class:`PresetError` line
with the place (``<source>:<line>:<column>``) and the limit.
"""

from __future__ import annotations

import re
import typing
from collections.abc import Mapping
from typing import Any

import yaml

from server.schema.errors import PresetError
from server.schema.fields import show_value, text_problem

__all__ = ["MAX_YAML_BYTES", "MAX_DEPTH", "MAX_NODES", "check_structure", "parse_yaml", "parse_value", "dump_yaml", "too_big"]


MAX_YAML_BYTES: int = 128 * 1024
"""Largest preset text accepted [bytes of UTF-8], checked before parsing.

A shipped preset is 2-3.5 KB; 128 KiB leaves room for long minimum-jerk
waypoint lists and comments while bounding the parser's work (the pure-Python
YAML parser reads about 150 KB/s of dense lists)."""

MAX_DEPTH: int = 20
"""Deepest nesting of lists and mappings accepted, the top-level mapping being level 1.

The shipped presets need 4 (``reference.waypoints[j]``). Checked while the
YAML node tree is composed (before the recursive composer could exhaust the
Python stack) and, for dict bodies, by :func:`preset_from_dict`."""

MAX_NODES: int = 10_000
"""Most values (mapping keys, mapping values, list items, the lists and
mappings themselves) in one preset. A shipped preset has 150-200; the
limit bounds the parse and validation time and the length of error reports."""

# A number written with more characters than this is refused before int()/float()
# see it: Python >= 3.11 refuses > 4300 digits with a ValueError anyway, 3.10
# would spend quadratic time on them (and on sexagesimal 1:0:0:...).
_MAX_NUMBER_CHARS = 100

_YAML_TAG = "tag:yaml.org,2002:"
# Explicit tags a preset may carry: the JSON-compatible core schema. Everything
# else (!!python/..., !!binary, !!set, !!omap, !!timestamp, local !tags) is refused.
_PLAIN_TAGS = frozenset(_YAML_TAG + t for t in ("str", "int", "float", "bool", "null", "seq", "map"))


def _kib(n: int) -> str:
    return f"{n / 1024:.1f} KiB" if n < 1024 * 1024 else f"{n / (1024 * 1024):.1f} MiB"


def too_big(source: str, size: str) -> PresetError:
    msg = (
        f"{source}: too large to be a preset: {size}; the limit is MAX_YAML_BYTES = {MAX_YAML_BYTES} bytes "
        f"({_kib(MAX_YAML_BYTES)}; a shipped preset is about 3 KB)"
    )
    return PresetError.one(msg, source=source)


class _Refused(yaml.MarkedYAMLError):
    """Well-formed YAML that a preset may not contain (an alias, a tag, too deep, too many values)."""

    def __init__(self, problem: str, mark: Any) -> None:
        super().__init__(problem=problem, problem_mark=mark)


def _tag_shown(tag: str) -> str:
    return "!!" + tag[len(_YAML_TAG) :] if tag.startswith(_YAML_TAG) else tag


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader for hostile input.

    On top of ``yaml.SafeLoader`` (no Python objects), it refuses: a key given
    twice in one mapping (yaml would keep the last silently), a key that is a
    list, a mapping or not a string, anchors and aliases (no preset needs them,
    and they are how a "billion laughs" document blows up), explicit tags outside
    the JSON-compatible core schema, nesting deeper than :data:`MAX_DEPTH`, more
    than :data:`MAX_NODES` values, numbers longer than 100 characters. Every
    refusal is a ``yaml.MarkedYAMLError`` with the line and column, raised while
    the node tree is composed, before anything is constructed.
    """

    def __init__(self, stream: Any) -> None:
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        mark = event.start_mark
        if isinstance(event, yaml.AliasEvent):
            raise _Refused(f"alias *{event.anchor} refused: a preset may not use anchors or aliases (&name / *name)", mark)
        if event.anchor is not None:
            raise _Refused(f"anchor &{event.anchor} refused: a preset may not use anchors or aliases (&name / *name)", mark)
        tag = getattr(event, "tag", None)
        if tag not in (None, "!") and tag not in _PLAIN_TAGS:
            raise _Refused(
                f"tag {_tag_shown(tag)} refused: a preset is plain YAML (mappings, lists, numbers, strings, "
                "true/false, null); allowed explicit tags: " + ", ".join(sorted(_tag_shown(t) for t in _PLAIN_TAGS)),
                mark,
            )
        self._nodes += 1
        if self._nodes > MAX_NODES:
            raise _Refused(
                f"more than MAX_NODES = {MAX_NODES} values (keys, values, list items); a shipped preset has about 200",
                mark,
            )
        collection = isinstance(event, (yaml.SequenceStartEvent, yaml.MappingStartEvent))
        if collection:
            self._depth += 1
            if self._depth > MAX_DEPTH:
                raise _Refused(
                    f"nested deeper than MAX_DEPTH = {MAX_DEPTH} levels of lists/mappings; a shipped preset needs 4",
                    mark,
                )
        try:
            return super().compose_node(parent, index)
        finally:
            if collection:
                self._depth -= 1

    def construct_object(self, node: yaml.Node, deep: bool = False) -> Any:
        # SafeConstructor lets a few Python errors through (2001-13-45 -> ValueError
        # from datetime, 5000 digits -> ValueError from int): give them a place.
        try:
            return super().construct_object(node, deep=deep)
        except yaml.YAMLError:
            raise
        except (ValueError, TypeError, ArithmeticError) as e:
            shown = node.value if isinstance(node, yaml.ScalarNode) else node.id
            raise yaml.constructor.ConstructorError(
                None, None, f"cannot read the value {show_value(shown, 40)}: {str(e).splitlines()[0]}", node.start_mark
            ) from None


def _construct_number(kind: str) -> Any:
    base = getattr(yaml.SafeLoader, f"construct_yaml_{kind}")

    def construct(loader: _UniqueKeyLoader, node: yaml.ScalarNode) -> Any:
        if len(node.value) > _MAX_NUMBER_CHARS:
            raise _Refused(
                f"a number written with {len(node.value)} characters refused; at most {_MAX_NUMBER_CHARS}", node.start_mark
            )
        return base(loader, node)

    return construct


def _construct_mapping(loader: _UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
    seen: dict[Any, Any] = {}
    for key_node, _ in node.value:
        if not isinstance(key_node, yaml.ScalarNode):
            raise _Refused("a list or mapping used as a key; keys are names (plant, rho, ...)", key_node.start_mark)
        key = loader.construct_object(key_node, deep=deep)
        if not isinstance(key, str):
            written = key_node.value if len(key_node.value) <= 40 else key_node.value[:37] + "..."
            kind = (
                "true/false"
                if isinstance(key, bool)
                else "null"
                if key is None
                else "a number"
                if isinstance(key, (int, float))
                else type(key).__name__
            )
            raise _Refused(
                f"the key {written or '(empty)'} reads as {kind}, not a name; keys are names "
                f"(quote it if it is one: '{written}')",
                key_node.start_mark,
            )
        if key in seen:
            raise yaml.constructor.ConstructorError(
                "while constructing a mapping", node.start_mark, f"found the key {key!r} twice", key_node.start_mark
            )
        seen[key] = True
    return loader.construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
_UniqueKeyLoader.add_constructor(_YAML_TAG + "int", _construct_number("int"))
_UniqueKeyLoader.add_constructor(_YAML_TAG + "float", _construct_number("float"))
# PyYAML follows YAML 1.1, where `1e-4` (no dot) is a string; read it as the
# number everybody means (YAML 1.2).
_UniqueKeyLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def _check_text(text: Any, source: str) -> None:
    """Refuse what is not text, or text over :data:`MAX_YAML_BYTES`, before parsing."""
    if isinstance(text, (bytes, bytearray, memoryview)):
        msg = f"{source}: got bytes, expected text (str); decode it first, or use preset_from_upload(data) for uploaded bytes"
        raise PresetError.one(msg, source=source)
    if not isinstance(text, str):
        msg = f"{source}: expected YAML text (str), got {type(text).__name__}"
        raise PresetError.one(msg, source=source)
    if len(text) > MAX_YAML_BYTES:  # at least one byte per character: no need to encode
        raise too_big(source, f"{len(text)} characters")
    size = len(text.encode("utf-8", "surrogatepass"))
    if size > MAX_YAML_BYTES:
        raise too_big(source, f"{size} bytes of UTF-8")


def parse_yaml(text: str, source: str) -> Any:
    _check_text(text, source)
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader subclass)
    except _Refused as e:
        m = e.problem_mark
        msg = f"{source}:{m.line + 1}:{m.column + 1}: {e.problem}"
        raise PresetError.one(msg, source=source) from None
    except yaml.reader.ReaderError as e:
        # Control characters, NUL, unpaired surrogates: not text; often a binary file.
        ch = e.character if isinstance(e.character, int) else ord(e.character)
        line = text.count("\n", 0, e.position) + 1
        col = e.position - (text.rfind("\n", 0, e.position) + 1) + 1
        msg = (
            f"{source}:{line}:{col}: not YAML text: the character U+{ch:04X} is not allowed "
            "(control characters and unpaired surrogates are refused; is it a binary file?)"
        )
        raise PresetError.one(msg, source=source) from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        problem = getattr(e, "problem", None) or str(e)
        context = getattr(e, "context", None)
        where = f"{source}:{mark.line + 1}:{mark.column + 1}" if mark is not None else source
        msg = (
            f"{where}: malformed YAML (line {mark.line + 1}, column {mark.column + 1}): {problem}"
            if mark
            else f"{where}: malformed YAML: {problem}"
        )
        if context:
            msg += f" ({context})"
        msg = " ".join(msg.split("\n"))
        raise PresetError.one(msg, source=source) from None
    except RecursionError:  # pragma: no cover - MAX_DEPTH stops the composer long before
        msg = f"{source}: nested too deeply; the limit is MAX_DEPTH = {MAX_DEPTH} levels of lists/mappings"
        raise PresetError.one(msg, source=source) from None


def check_structure(data: Any, source: str) -> None:
    """Refuse plain data (a REST body, parsed YAML) beyond :data:`MAX_DEPTH` or :data:`MAX_NODES`.

    Iterative, so a 10 000-deep or self-referencing body cannot exhaust the
    stack (pydantic, ``copy.deepcopy`` and the error formatter all recurse);
    counts before it descends, so a list of a million items is refused
    without walking it. Also refuses non-string keys, strings longer than
    :data:`MAX_YAML_BYTES` and keys or strings that are not text (a lone
    surrogate, :func:`text_problem`), before anything echoes them.
    """

    def fail(what: str) -> typing.NoReturn:
        msg = f"{source}: {what}"
        raise PresetError.one(msg, source=source)

    def where(path: str) -> str:
        return path if len(path) <= 120 else "..." + path[-117:]

    nodes = 1
    stack: list[tuple[Any, int, str]] = [(data, 1, "")]
    while stack:
        obj, depth, path = stack.pop()
        if isinstance(obj, str):
            if len(obj) > MAX_YAML_BYTES:
                fail(
                    f"{where(path) or '<top level>'}: a string of {len(obj)} characters; "
                    f"the limit is MAX_YAML_BYTES = {MAX_YAML_BYTES}"
                )
            bad = text_problem(obj)
            if bad:
                fail(f"{where(path) or '<top level>'} = {show_value(obj, 40)}: {bad}; allowed: Unicode text")
            continue
        if isinstance(obj, Mapping):
            items: Any = obj.items()
            nodes += 2 * len(obj)
        elif isinstance(obj, (list, tuple, set, frozenset)):
            items = enumerate(obj)
            nodes += len(obj)
        else:
            continue
        if depth > MAX_DEPTH:
            fail(
                f"{where(path) or '<top level>'}: nested deeper than MAX_DEPTH = {MAX_DEPTH} levels of "
                "lists/mappings; a shipped preset needs 4"
            )
        if nodes > MAX_NODES:
            fail(
                f"{where(path) or '<top level>'}: more than MAX_NODES = {MAX_NODES} values (keys, values, list items); "
                "a shipped preset has about 200"
            )
        is_map = isinstance(obj, Mapping)
        for k, v in items:
            if is_map and not isinstance(k, str):
                fail(
                    f"{where(path) or '<top level>'}: the key {show_value(k, 40)} is not a string; keys are names (plant, rho, ...)"
                )
            if is_map and len(k) > 100:
                fail(
                    f"{where(path) or '<top level>'}: a key of {len(k)} characters; keys are names (plant, rho, ...), at most 100"
                )
            if is_map and text_problem(k):
                fail(
                    f"{where(path) or '<top level>'}: the key {show_value(k, 40)}: {text_problem(k)}; keys are names (plant, rho, ...)"
                )
            key = (f"{path}.{k[:40]}" if path else k[:40]) if is_map else f"{path}[{k}]"
            stack.append((v, depth + 1, key))


class _Dumper(yaml.SafeDumper):
    """Block mappings, flow lists of numbers: ``K: [1600.0, ...]`` as a person writes it."""


def _represent_list(dumper: yaml.SafeDumper, data: list[Any]) -> yaml.Node:
    flat = all(not isinstance(x, (list, tuple, dict)) for x in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flat)


_Dumper.add_representer(list, _represent_list)


def dump_yaml(data: Mapping[str, Any]) -> str:
    """YAML text of plain preset data, keys in the order given (the schema's field order for a dump)."""
    return yaml.dump(dict(data), Dumper=_Dumper, sort_keys=False, default_flow_style=False, width=100)


def parse_value(raw: str) -> Any:
    """One YAML value (``5``, ``[1, 2]``, ``{kind: hold}``, ``1e-4``) read by the hardened loader; raises ``yaml.YAMLError``."""
    return yaml.load(raw, Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader subclass)
