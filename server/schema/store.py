"""The user presets folder: presets saved from the dashboard ("Save as"), by name.

A user preset is one ``<name>.yaml`` file, written by :meth:`Preset.to_yaml`,
in a flat folder: ``$PETC_PRESETS_DIR`` if set, else
``$XDG_DATA_HOME/petc-dashboard/presets`` (``XDG_DATA_HOME`` defaulting to
``~/.local/share``). The shipped ``presets/`` folder is never written: a user
preset may not take a shipped preset's name (compared case-insensitively) and
the store refuses that folder as its root.

Names come from the browser, so they are checked before they touch the file
system: ``[A-Za-z0-9][A-Za-z0-9_.-]{0,63}``, ASCII only, no ``..``, no
``.yaml`` suffix (the store adds it), no Windows device name, and the file
must resolve inside the root (a symlink pointing outside is refused).

Typical use::

    store = UserPresets()                       # or UserPresets(Path("/data/presets"))
    store.save(preset, "iiwa14_soft")           # -> .../iiwa14_soft.yaml, name field = "iiwa14_soft"
    store.list()                                # [("iiwa14_soft", "..."), ...]
    p = load_any("iiwa14_soft", store, ["trigger.alpha=0.01"])

:meth:`UserPresets.list` reads and validates a file once: it keeps each
file's description with the file's inode, modification time and size, reads
it again only when one of them changes, and forgets a file that is gone (500
presets listed in milliseconds, not seconds).

Every method raises :class:`~server.schema.PresetError` (or one of the
subclasses here, which say which HTTP status fits) with a one-line message.
Saving is atomic: a temporary file in the folder, then ``os.replace``, so a
reader never sees half a preset and a crash leaves the old file whole.
"""

from __future__ import annotations

import builtins
import difflib
import json
import logging
import os
import re
import stat
import tempfile
import threading
import time
import unicodedata
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from server.schema.errors import PresetError
from server.schema.fields import NAME_CHAR, NAME_START, name_ok
from server.schema.loading import load_preset, looks_like_path, preset_from_dict, preset_from_file, shipped_dir
from server.schema.preset import Preset
from server.schema.yaml_io import MAX_YAML_BYTES

__all__ = [
    "NAME_PATTERN",
    "PresetNameError",
    "PresetNotFoundError",
    "PresetExistsError",
    "UserPresets",
    "default_root",
    "load_any",
]

_log = logging.getLogger(__name__)

NAME_PATTERN = NAME_START + NAME_CHAR + "{0,63}"
"""A user preset's name (the file stem): 1 to 64 ASCII letters, digits, ``_``, ``.``, ``-``,
starting with a letter or digit; also no ``..`` and not ending in ``.yaml`` / ``.yml``."""

_NAME_RE = re.compile(NAME_PATTERN, re.ASCII)
_RULE = (
    f"allowed: {NAME_PATTERN} (1 to 64 ASCII letters, digits, '_', '.', '-', starting with a letter or digit; "
    "no '..'; without the .yaml suffix)"
)
# Device names on Windows, with or without an extension; refused so a folder
# can be copied between machines.
_DEVICE_NAMES = frozenset(["con", "prn", "aux", "nul", *(f"com{i}" for i in range(10)), *(f"lpt{i}" for i in range(10))])
_SUFFIX = ".yaml"
_TMP_SUFFIX = ".tmp"  # a save writes ".<name>.<pid>.<random>.tmp" first, then renames it
_TMP_STALE_S = 3600.0  # a temporary file this old is a leftover, whoever wrote it


class PresetNameError(PresetError):
    """A user preset name that is not allowed (bad characters, length, a shipped name): HTTP 422."""


class PresetNotFoundError(PresetError):
    """No preset of that name: HTTP 404."""


class PresetExistsError(PresetError):
    """Saving over an existing user preset without ``overwrite=True``: HTTP 409."""


def default_root() -> Path:
    """The default user presets folder, read from the environment at each call.

    ``$PETC_PRESETS_DIR`` if set and not empty, else
    ``$XDG_DATA_HOME/petc-dashboard/presets``; ``XDG_DATA_HOME`` defaults to
    ``~/.local/share`` when unset, empty or relative (as the XDG spec says).
    """
    env = os.environ.get("PETC_PRESETS_DIR")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_DATA_HOME", "")
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".local" / "share"
    return base / "petc-dashboard" / "presets"


def _shipped_names() -> list[str]:
    return sorted(e.name[: -len(_SUFFIX)] for e in shipped_dir().iterdir() if e.name.endswith(_SUFFIX) and e.is_file())


def _shipped_path() -> Path | None:
    try:
        return Path(os.fspath(shipped_dir())).resolve()  # type: ignore[arg-type]
    except TypeError:  # pragma: no cover - presets inside a zip: nothing on disk to protect
        return None


def _shipped_clash(name: str, shipped: Sequence[str]) -> str | None:
    """Why ``name`` may not name a user preset because a shipped preset has it (case-insensitively), or None."""
    folded = name.casefold()
    clash = [n for n in shipped if n.casefold() == folded]
    return f"name = {name!r}: {clash[0]!r} is a shipped preset; choose another name" if clash else None


@dataclass(frozen=True)
class _Listed:
    """What :meth:`UserPresets.list` keeps of a file it read: the stat it read it at, and its description
    (None: the file is not a valid preset, and that was logged once)."""

    key: tuple[int, int, int]  # (st_ino, st_mtime_ns, st_size): an atomic save changes the inode too
    description: str | None


def _name_problem(name: object) -> str | None:
    """Why ``name`` is not a valid store name, or None."""
    if not isinstance(name, str):
        return f"name = {name!r}: must be a string; {_RULE}"
    shown = ascii(name) if len(name) <= 80 else ascii(name[:77]) + "..."
    if not name:
        return f"name = '': must not be empty; {_RULE}"
    if len(name) > 64:
        return f"name = {shown}: is {len(name)} characters long, at most 64; {_RULE}"
    if not name_ok(name, _NAME_RE):
        if not ("A" <= name[0] <= "Z" or "a" <= name[0] <= "z" or "0" <= name[0] <= "9"):
            i = 0
        else:
            i = next((k for k, c in enumerate(name) if not (c.isascii() and (c.isalnum() or c in "_.-"))), len(name) - 1)
        c = name[i]
        what = unicodedata.name(c, "a control character") if not c.isascii() or not c.isprintable() else repr(c)
        there = "is not allowed first (start with an ASCII letter or digit)" if i == 0 else "is not allowed"
        return f"name = {shown}: character {i} (U+{ord(c):04X}, {what}) {there}; {_RULE}"
    if ".." in name:
        return f"name = {shown}: must not contain '..'; {_RULE}"
    if name.lower().endswith((".yaml", ".yml")):
        stem = name.rsplit(".", 1)[0]
        return f"name = {shown}: leave out the .yaml suffix (the store adds it), e.g. {stem!r}; {_RULE}"
    if name.split(".", 1)[0].lower() in _DEVICE_NAMES:
        return f"name = {shown}: is a reserved device name on Windows; choose another name"
    return None


class UserPresets:
    """A folder of user presets, one ``<name>.yaml`` each.

    Safe to share between threads (every write goes through its own
    temporary file and an atomic rename); the last of two concurrent saves
    with ``overwrite=True`` wins.

    Args:
        root: The folder; None for :func:`default_root`. It need not exist
            yet: :meth:`save` creates it.

    Raises:
        PresetError: ``root`` is (or is inside) the shipped ``presets/`` folder.
    """

    def __init__(self, root: Path | str | os.PathLike[str] | None = None) -> None:
        self._root = Path(root).expanduser() if root is not None else default_root()
        self._root = Path(os.path.abspath(self._root))
        self._listed: dict[str, _Listed] = {}  # list()'s cache, by name
        self._listed_lock = threading.Lock()
        shipped = _shipped_path()
        real = self._real_root()
        if shipped is not None and (real == shipped or real.is_relative_to(shipped)):
            raise PresetError.one(
                f"{self._root}: is the shipped presets folder; user presets need their own folder "
                "(set PETC_PRESETS_DIR or pass root)"
            )

    @property
    def root(self) -> Path:
        """The folder (absolute, as given: not resolved)."""
        return self._root

    def __repr__(self) -> str:
        return f"UserPresets({str(self._root)!r})"

    def _real_root(self) -> Path:
        try:
            return self._root.resolve()
        except (OSError, RuntimeError) as e:
            raise PresetError.one(f"{self._root}: cannot resolve the user presets folder: {e}") from None

    # ---- names and paths

    def check_name(self, name: str) -> str:
        """``name`` if it may name a user preset; else raise.

        Raises:
            PresetNameError: the name breaks :data:`NAME_PATTERN` or its extra
                rules, or is a shipped preset's name (case-insensitively).
        """
        problem = _name_problem(name) or _shipped_clash(name, _shipped_names())
        if problem:
            raise PresetNameError.one(problem, source=str(self._root))
        return name

    def path(self, name: str) -> Path:
        """The file of user preset ``name`` (it may not exist yet).

        Raises:
            PresetNameError: an invalid name (see :meth:`check_name`), or a
                file that is a symlink resolving outside the root, or not a
                regular file.
        """
        self.check_name(name)
        real_root = self._real_root()
        p = self._root / f"{name}{_SUFFIX}"
        if os.path.lexists(p):
            try:
                real = p.resolve(strict=True)
            except (OSError, RuntimeError) as e:
                raise PresetNameError.one(
                    f"name = {name!r}: {p} cannot be resolved ({e}); remove it or choose another name"
                ) from None
            if not real.is_relative_to(real_root):
                raise PresetNameError.one(
                    f"name = {name!r}: {p} is a symlink to {real}, outside the user presets folder {real_root}; refused"
                )
            if not real.is_file():
                raise PresetNameError.one(f"name = {name!r}: {p} is not a regular file; refused")
        return p

    def _valid(self, name: str) -> bool:
        try:
            self.path(name)
        except PresetError:
            return False
        return True

    def names(self) -> list[str]:
        """The user presets' names, sorted; [] when the folder does not exist.

        Files that cannot be a user preset (a name breaking the rules, a
        shipped name, a symlink outside the folder) are skipped and logged;
        the contents are not read (:meth:`list` does that).
        """
        return [name for name, _ in self._scan()]

    def _scan(self) -> builtins.list[tuple[str, os.stat_result]]:
        """(name, the file's stat) of every file that may be a user preset (:meth:`names`), sorted by name.

        A plain file in the folder needs only its name checked; a symlink or anything else gets all of
        :meth:`path`'s checks (inside the folder, a regular file).
        """
        try:
            entries = builtins.list(os.scandir(self._real_root()))
        except FileNotFoundError:
            return []
        except OSError as e:
            _log.warning("user presets folder %s cannot be listed: %s", self._root, e)
            return []
        shipped = _shipped_names()
        out = []
        for entry in entries:
            if not entry.name.endswith(_SUFFIX) or entry.name.startswith("."):
                continue  # our own temporary files are ".<name>.*.tmp"
            stem = entry.name[: -len(_SUFFIX)]
            try:
                if entry.is_symlink() or not entry.is_file(follow_symlinks=False):
                    self.path(stem)
                elif problem := _name_problem(stem) or _shipped_clash(stem, shipped):
                    raise PresetNameError.one(problem, source=str(self._root))
                out.append((stem, entry.stat()))
            except PresetError as e:
                _log.warning("skipping %s: %s", entry.path, e)
            except OSError as e:  # gone or unreadable since the folder was listed
                _log.warning("skipping %s: %s", entry.path, e)
        return sorted(out, key=lambda item: item[0])

    def list(self) -> builtins.list[tuple[str, str]]:
        """(name, description) of every user preset that loads, sorted by name.

        A file that cannot be read or is not a valid preset is skipped and
        logged (with the reason), so one bad file never hides the others.
        Each file is read and validated once: again only when its inode,
        modification time or size changed (a save replaces the file); a
        file that is gone is forgotten.
        """
        scanned = self._scan()
        with self._listed_lock:
            known = dict(self._listed)
        listed: dict[str, _Listed] = {}
        for name, st in scanned:
            key = (st.st_ino, st.st_mtime_ns, st.st_size)
            entry = known.get(name)
            if entry is None or entry.key != key:
                entry = _Listed(key, self._description(name))
            listed[name] = entry
        with self._listed_lock:
            self._listed = listed
        return [(name, e.description) for name, e in listed.items() if e.description is not None]

    def _description(self, name: str) -> str | None:
        """The description of user preset ``name``, read and validated; None (logged) when it does not load."""
        try:
            return self.load(name).description
        except PresetError as e:
            _log.warning("skipping user preset %s: %s", name, " / ".join(str(e).splitlines()))
            return None

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and self._valid(name) and self.path(name).is_file()

    def remove_leftovers(self) -> list[str]:
        """Remove the temporary files of saves that never finished (the process was killed meanwhile).

        A save writes ``.<name>.<pid>.<random>.tmp`` and renames it: one whose
        writer (``pid``) is no longer running, or older than an hour, is a
        leftover. Files of a save in progress in another process are kept.
        Called when ``petc serve`` starts.

        Returns:
            The names of the files removed.
        """
        try:
            entries = builtins.list(os.scandir(self._real_root()))
        except OSError:
            return []
        now, removed = time.time(), []
        for entry in entries:
            if not (entry.name.startswith(".") and entry.name.endswith(_TMP_SUFFIX)) or not entry.is_file(follow_symlinks=False):
                continue
            parts = entry.name[1 : -len(_TMP_SUFFIX)].rsplit(".", 2)
            writer = int(parts[1]) if len(parts) == 3 and parts[1].isdigit() else None
            try:
                age = now - entry.stat(follow_symlinks=False).st_mtime
                # No pid in the name: written before pids were (older than a minute is no save in progress).
                stale = age > _TMP_STALE_S or (not _running(writer) if writer is not None else age > 60.0)
                if stale:
                    os.unlink(entry.path)
                    removed.append(entry.name)
            except OSError as e:
                _log.warning("user presets: cannot remove the leftover %s: %s", entry.path, e)
        if removed:
            _log.info("user presets: removed %d leftover temporary file(s) in %s", len(removed), self._root)
        return removed

    # ---- load, save, delete

    def load(self, name: str, overrides: Sequence[str] = ()) -> Preset:
        """Load user preset ``name``; its ``name`` field is set to ``name`` (the file stem).

        Args:
            name: The preset's name, without ``.yaml``.
            overrides: ``"key.path=value"`` strings, as for :func:`server.schema.load_preset`.

        Raises:
            PresetNameError: an invalid name.
            PresetNotFoundError: no such user preset (lists the user presets).
            PresetError: the file is unreadable, too large, not UTF-8, or not a valid preset.
        """
        p = self.path(name)
        if not p.is_file():
            raise self._not_found(name)
        # The file's own name field may differ (a copied file): the stem is the
        # preset's identity in the store. json.dumps quotes it, so "1e5" or "true"
        # stay strings when the override parses it as YAML.
        return preset_from_file(p, overrides=[f"name={json.dumps(name)}", *overrides])

    def _not_found(self, name: str) -> PresetNotFoundError:
        names = self.names()
        hint = difflib.get_close_matches(name, names, n=1)
        msg = f"no user preset {name!r} in {self._root}; user presets: {', '.join(names) or 'none'}" + (
            f"; did you mean {hint[0]}?" if hint else ""
        )
        return PresetNotFoundError.one(msg, source=str(self._root))

    def save(self, preset: Preset, name: str | None = None, *, overwrite: bool = False) -> Path:
        """Write ``preset`` as user preset ``name`` (default: ``preset.name``), atomically.

        The saved preset's ``name`` field is the file stem. The YAML is written
        to a temporary file in the folder (created if missing), flushed to
        disk, then renamed over the target, so readers see the old file or
        the new one, never a mix.

        Args:
            preset: A validated preset.
            name: The name to save under, without ``.yaml``; None: ``preset.name``.
            overwrite: Replace an existing user preset of that name.

        Returns:
            The file written.

        Raises:
            PresetNameError: an invalid or shipped name.
            PresetExistsError: the user preset exists and ``overwrite`` is false.
            PresetError: not a :class:`Preset`, the YAML would exceed
                ``MAX_YAML_BYTES``, or the folder cannot be written.
        """
        if not isinstance(preset, Preset):
            raise PresetError.one(f"save: expected a Preset, got {type(preset).__name__}")
        stem = preset.name if name is None else name
        target = self.path(stem)
        # Re-validate rather than model_copy (which skips validation): the saved file must load.
        data = preset.model_dump(mode="json")
        data["name"] = stem
        text = preset_from_dict(data, source=str(target)).to_yaml()
        size = len(text.encode("utf-8"))
        if size > MAX_YAML_BYTES:
            raise PresetError.one(
                f"{target}: the preset's YAML is {size} bytes, over MAX_YAML_BYTES = {MAX_YAML_BYTES}; "
                "it could not be loaded back"
            )
        if not overwrite and os.path.lexists(target):
            raise self._exists(stem, target)
        root = self._real_root()
        shipped = _shipped_path()
        if shipped is not None and (root == shipped or root.is_relative_to(shipped)):  # pragma: no cover - refused in __init__
            raise PresetError.one(f"{root}: is the shipped presets folder; refusing to write")
        try:
            root.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=root, prefix=f".{stem}.{os.getpid()}.", suffix=_TMP_SUFFIX)
        except OSError as e:
            raise PresetError.one(f"{root}: cannot create the user presets folder or write in it: {e}") from None
        try:
            with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.chmod(tmp, stat.S_IRUSR | stat.S_IWUSR | stat.S_IRGRP | stat.S_IROTH)
            if overwrite:
                os.replace(tmp, target)
            else:
                self._link_new(tmp, target, stem)
        except PresetError:
            raise
        except OSError as e:
            raise PresetError.one(f"{target}: cannot write the user preset: {e}") from None
        finally:
            if os.path.lexists(tmp):
                os.unlink(tmp)
        _fsync_dir(root)
        return target

    def _link_new(self, tmp: str, target: Path, stem: str) -> None:
        # A hard link fails if the target exists, closing the race between the
        # exists-check and the rename; where hard links are unsupported, rename.
        try:
            os.link(tmp, target)
        except FileExistsError:
            raise self._exists(stem, target) from None
        except OSError:
            if os.path.lexists(target):
                raise self._exists(stem, target) from None
            os.replace(tmp, target)

    def _exists(self, stem: str, target: Path) -> PresetExistsError:
        return PresetExistsError.one(
            f"name = {stem!r}: a user preset of that name exists ({target}); pass overwrite=True to replace it",
            source=str(self._root),
        )

    def delete(self, name: str) -> None:
        """Remove user preset ``name`` (a symlink inside the folder: the link, not its target).

        Raises:
            PresetNameError: an invalid or shipped name.
            PresetNotFoundError: no such user preset.
            PresetError: the file cannot be removed.
        """
        p = self.path(name)
        if not os.path.lexists(p):
            raise self._not_found(name)
        try:
            os.unlink(p)
        except FileNotFoundError:
            raise self._not_found(name) from None
        except OSError as e:
            raise PresetError.one(f"{p}: cannot delete the user preset: {e}") from None
        _fsync_dir(self._real_root())


def _running(pid: int) -> bool:
    """Whether a process ``pid`` exists (ours or another user's)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except PermissionError:  # another user's
        return True
    except (ProcessLookupError, OverflowError):
        return False
    return True


def _fsync_dir(path: Path) -> None:
    """Make a rename durable (POSIX); best effort."""
    if not hasattr(os, "O_DIRECTORY"):  # pragma: no cover - Windows
        return
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:  # pragma: no cover
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def load_any(name_or_path: str | os.PathLike[str], store: UserPresets | None = None, overrides: Sequence[str] = ()) -> Preset:
    """Load a shipped preset by name, else a user preset by name, else a YAML file by path.

    A path is for trusted callers (the CLI, tests): do not pass a string
    from a browser here, use ``store.load(name)`` for those.

    Args:
        name_or_path: A shipped name (``iiwa14_paper``), a user preset name, or a path.
        store: The user presets; None to look only at shipped presets and paths.
        overrides: ``"key.path=value"`` strings, applied in order.

    Raises:
        PresetNotFoundError: an unknown name (lists the shipped and user names)
            or a missing file.
        PresetError: any problem with the preset found.
    """
    shipped = _shipped_names()
    if not isinstance(name_or_path, os.PathLike):
        s = os.fspath(name_or_path)
        if s in shipped:
            return load_preset(s, overrides)
        if store is not None and not looks_like_path(s) and s in store:
            return store.load(s, overrides)
    s = os.fspath(name_or_path)
    path = Path(s)
    if isinstance(name_or_path, os.PathLike) or looks_like_path(s) or path.is_file():
        if not os.path.lexists(path):
            raise PresetNotFoundError.one(f"{s}: no such preset file", source=s)
        return preset_from_file(path, overrides=overrides)
    user = store.names() if store is not None else []
    hint = difflib.get_close_matches(s, shipped + user, n=1)
    where = f" (in {store.root})" if store is not None else " (no user presets folder)"
    msg = (
        f"unknown preset {s!r}; shipped: {', '.join(shipped)}; user{where}: {', '.join(user) or 'none'}; "
        "or a path to a .yaml file" + (f"; did you mean {hint[0]}?" if hint else "")
    )
    raise PresetNotFoundError.one(msg, source=s)
