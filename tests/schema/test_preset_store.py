"""The user presets store (server/schema/store.py): names, paths, atomic saves, load_any.

Every test works in its own tmp_path; the shipped presets/ folder is hashed
before the first test of this module and compared after the last.
"""

import hashlib
import logging
import os
import threading
from pathlib import Path

import pytest

from server import schema as P
from server.schema import store as S

SHIPPED = "iiwa14_paper"


def _shipped_state() -> dict[str, str]:
    root = Path(os.fspath(P.shipped_dir()))
    return {
        str(f.relative_to(root)): hashlib.sha256(f.read_bytes()).hexdigest()
        for f in sorted(root.rglob("*"))
        if f.is_file() and "__pycache__" not in f.parts
    }


@pytest.fixture(scope="module", autouse=True)
def shipped_folder_unchanged():
    before = _shipped_state()
    assert f"{SHIPPED}.yaml" in before
    yield
    assert _shipped_state() == before, "the shipped presets folder was modified"


@pytest.fixture(autouse=True)
def no_env_root(monkeypatch, tmp_path):
    # No test may fall back to the real ~/.local/share.
    monkeypatch.setenv("PETC_PRESETS_DIR", str(tmp_path / "env-root"))


@pytest.fixture
def store(tmp_path) -> S.UserPresets:
    return S.UserPresets(tmp_path / "user")


@pytest.fixture
def preset() -> P.Preset:
    return P.load_preset(SHIPPED)


def _files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir()) if folder.exists() else []


# --------------------------------------------------------------------------
# Round trip


def test_save_then_load_equals_the_preset_except_name(store, preset):
    path = store.save(preset, "my_case")
    assert path == store.root / "my_case.yaml"
    loaded = store.load("my_case")
    assert loaded.name == "my_case"
    assert loaded != preset
    assert loaded.model_dump(exclude={"name"}) == preset.model_dump(exclude={"name"})
    # The file itself carries the stem as its name and is a plain preset.
    assert P.preset_from_file(path) == loaded
    assert "name: my_case\n" in path.read_text(encoding="utf-8")
    assert store.names() == ["my_case"]
    assert store.list() == [("my_case", preset.description)]
    assert "my_case" in store and "other" not in store and "../x" not in store


def test_save_defaults_to_the_presets_own_name(store):
    data = P.load_preset("iiwa14_hold").resolved()
    data["name"] = "hold-2.v1"
    p = P.preset_from_dict(data)
    assert store.save(p).name == "hold-2.v1.yaml"
    assert store.load("hold-2.v1") == p


def test_loading_a_copied_file_takes_the_file_stem_as_name(store, preset):
    store.root.mkdir(parents=True)
    (store.root / "copied.yaml").write_text(preset.to_yaml(), encoding="utf-8")  # name: iiwa14_paper inside
    assert store.load("copied").name == "copied"
    assert store.load("copied", ["trigger.alpha=0.01"]).trigger.alpha == 0.01


@pytest.mark.parametrize("name", ["1e5", "true", "null", "0x1F", "123"])
def test_names_that_look_like_yaml_values_stay_strings(store, preset, name):
    store.save(preset, name)
    assert store.load(name).name == name


def test_missing_folder_lists_nothing_and_is_not_created(store):
    assert store.names() == [] and store.list() == []
    assert not store.root.exists()


def test_save_creates_nested_folders(tmp_path, preset):
    store = S.UserPresets(tmp_path / "a" / "b" / "c")
    store.save(preset, "x")
    assert _files(tmp_path / "a" / "b" / "c") == ["x.yaml"]


# --------------------------------------------------------------------------
# Overwrite, atomicity


def test_overwrite_is_refused_without_the_flag(store, preset):
    path = store.save(preset, "mine")
    before = path.read_bytes()
    other = P.load_preset(SHIPPED, ["trigger.alpha=0.01"])
    with pytest.raises(S.PresetExistsError) as info:
        store.save(other, "mine")
    assert "name = 'mine'" in str(info.value) and "overwrite=True" in str(info.value)
    assert path.read_bytes() == before
    store.save(other, "mine", overwrite=True)
    assert store.load("mine").trigger.alpha == 0.01
    assert _files(store.root) == ["mine.yaml"]


def test_save_leaves_no_temporary_files(store, preset):
    for i in range(5):
        store.save(preset, f"p{i}")
        store.save(preset, f"p{i}", overwrite=True)
    assert _files(store.root) == [f"p{i}.yaml" for i in range(5)]


@pytest.mark.parametrize("overwrite", [False, True])
def test_a_failed_write_keeps_the_old_file_and_no_temp(store, preset, monkeypatch, overwrite):
    path = store.save(preset, "mine" if overwrite else "old")
    before = path.read_bytes()

    def broken(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", broken)
    monkeypatch.setattr(os, "link", broken)
    with pytest.raises(P.PresetError, match="cannot write the user preset: .*No space left"):
        store.save(P.load_preset(SHIPPED, ["trigger.alpha=0.01"]), "mine", overwrite=overwrite)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert _files(store.root) == ["mine.yaml" if overwrite else "old.yaml"]


def test_a_failed_serialisation_writes_nothing(store, preset, monkeypatch):
    def broken(self):
        raise RuntimeError("boom")

    monkeypatch.setattr(P.Preset, "to_yaml", broken)
    with pytest.raises(RuntimeError):
        store.save(preset, "x")
    assert _files(store.root) == []


def test_concurrent_creates_of_one_name_let_exactly_one_win(store, preset):
    variants = [P.load_preset(SHIPPED, [f"trigger.alpha={0.001 * (i + 1)}"]) for i in range(8)]
    results: list[object] = [None] * len(variants)
    barrier = threading.Barrier(len(variants))

    def save(i):
        barrier.wait()
        try:
            store.save(variants[i], "race")
            results[i] = "ok"
        except S.PresetExistsError:
            results[i] = "exists"

    threads = [threading.Thread(target=save, args=(i,)) for i in range(len(variants))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results.count("ok") == 1 and results.count("exists") == len(variants) - 1
    winner = results.index("ok")
    assert store.load("race").trigger.alpha == variants[winner].trigger.alpha
    assert _files(store.root) == ["race.yaml"]


def test_a_preset_too_large_to_load_back_is_not_saved(store):
    data = P.load_preset("fr3_paper_h1").resolved()
    ref = data["reference"]
    assert ref["kind"] == "minjerk"
    # 1000 waypoints: under MAX_NODES, over MAX_YAML_BYTES once written out with full floats.
    ref["waypoints"] = [[0.1234567891234 + 1e-13 * i] * 7 for i in range(1000)]
    ref["durations"] = [10.0] * 999
    data["limits"]["q_lo"] = [-2.0] * 7
    data["limits"]["q_hi"] = [2.0] * 7
    data["initial"]["offset"] = [0.0] * 7
    p = P.preset_from_dict(data)
    assert len(p.to_yaml().encode()) > P.MAX_YAML_BYTES
    with pytest.raises(P.PresetError, match="over MAX_YAML_BYTES"):
        store.save(p, "big")
    assert _files(store.root) == []


def test_save_refuses_what_is_not_a_preset(store, preset):
    with pytest.raises(P.PresetError, match="expected a Preset, got dict"):
        store.save(preset.resolved(), "x")  # type: ignore[arg-type]


# --------------------------------------------------------------------------
# Names and paths


BAD_NAMES = [
    "../x",
    "/etc/passwd",
    "a/b",
    "a\\b",
    "..",
    ".",
    ".hidden",
    "x.yaml",
    "x.YML",
    "",
    "a" * 65,
    "nul\x00",
    "ok\n",
    " lead",
    "sp ace",
    "-dash",
    "_under",
    "a..b",
    "iiwa14_\u0440aper",  # Cyrillic er
    "\uff41bc",  # fullwidth a
    "caf\u00e9",
    "x\u200b",  # zero-width space
    "CON",
    "nul.v2",
    "~root",
    "$HOME",
]


@pytest.mark.parametrize("name", BAD_NAMES, ids=[ascii(n)[:24] for n in BAD_NAMES])
def test_bad_names_are_refused_everywhere(tmp_path, store, preset, name):
    outside_before = _files(tmp_path)
    for call in (
        lambda: store.path(name),
        lambda: store.load(name),
        lambda: store.save(preset, name),
        lambda: store.save(preset, name, overwrite=True),
        lambda: store.delete(name),
    ):
        with pytest.raises(S.PresetNameError) as info:
            call()
        msg = str(info.value)
        assert msg.startswith("name = "), msg
        assert "\n" not in msg
        assert S.NAME_PATTERN in msg or "Windows" in msg, msg
    assert name not in store
    assert _files(tmp_path) == outside_before
    assert _files(store.root) == []


def test_name_messages_say_what_is_wrong(store):
    def msg(name):
        with pytest.raises(S.PresetNameError) as info:
            store.path(name)
        return str(info.value)

    assert "must not be empty" in msg("")
    assert "65 characters long, at most 64" in msg("a" * 65)
    assert "leave out the .yaml suffix" in msg("x.yaml") and "'x'" in msg("x.yaml")
    assert "must not contain '..'" in msg("a..b")
    assert "CYRILLIC SMALL LETTER ER" in msg("iiwa14_\u0440aper") and "\\u0440" in msg("iiwa14_\u0440aper")
    assert "U+0000" in msg("nul\x00")
    assert "character 1 (U+002F, '/')" in msg("a/b")
    assert "must be a string" in msg(None)  # type: ignore[arg-type]


def test_longest_and_shortest_names_are_allowed(store, preset):
    for name in ("a" * 64, "7", "A-b_c.d"):
        assert store.path(name) == store.root / f"{name}.yaml"
        store.save(preset, name)
    assert store.names() == sorted(["a" * 64, "7", "A-b_c.d"])


@pytest.mark.parametrize("name", [SHIPPED, SHIPPED.upper(), "IIWA14_Paper", "fr3_paper_h1", "Iiwa14_Hold"])
def test_shipped_names_are_refused(store, preset, name):
    with pytest.raises(S.PresetNameError, match="is a shipped preset; choose another name"):
        store.save(preset, name)
    with pytest.raises(S.PresetNameError, match="is a shipped preset"):
        store.load(name)
    assert _files(store.root) == []


def test_saving_a_shipped_preset_under_its_own_name_is_refused(store, preset):
    with pytest.raises(S.PresetNameError, match=f"'{SHIPPED}' is a shipped preset; choose another name"):
        store.save(preset)


def _outside_preset(tmp_path: Path) -> Path:
    outside = tmp_path / "outside"
    outside.mkdir()
    target = outside / "secret.yaml"
    target.write_text(P.load_preset("iiwa14_hold").to_yaml(), encoding="utf-8")
    return target


@pytest.mark.skipif(not hasattr(os, "symlink"), reason="symlinks")
def test_symlink_pointing_outside_is_refused(tmp_path, store, preset, caplog):
    target = _outside_preset(tmp_path)
    before = target.read_bytes()
    store.root.mkdir(parents=True)
    (store.root / "evil.yaml").symlink_to(target)
    for call in (
        lambda: store.load("evil"),
        lambda: store.save(preset, "evil", overwrite=True),
        lambda: store.delete("evil"),
        lambda: store.path("evil"),
    ):
        with pytest.raises(S.PresetNameError, match="^name = 'evil': .* outside the user presets folder"):
            call()
    with caplog.at_level(logging.WARNING, logger="server.schema.store"):
        assert store.names() == [] and store.list() == []
    assert "evil.yaml" in caplog.text
    assert target.read_bytes() == before
    assert (store.root / "evil.yaml").is_symlink()


@pytest.mark.skipif(not hasattr(os, "symlink"), reason="symlinks")
def test_symlinked_directory_and_dangling_links_are_refused(tmp_path, store):
    store.root.mkdir(parents=True)
    (store.root / "dir.yaml").symlink_to(tmp_path, target_is_directory=True)
    (store.root / "gone.yaml").symlink_to(tmp_path / "does-not-exist.yaml")
    with pytest.raises(S.PresetNameError):
        store.path("dir")
    with pytest.raises(S.PresetNameError):
        store.load("gone")
    assert store.names() == []


@pytest.mark.skipif(not hasattr(os, "symlink"), reason="symlinks")
def test_symlink_inside_the_folder_is_followed_and_delete_removes_the_link(store, preset):
    store.save(preset, "real")
    (store.root / "alias.yaml").symlink_to(store.root / "real.yaml")
    assert store.load("alias").name == "alias"
    store.delete("alias")
    assert _files(store.root) == ["real.yaml"]


@pytest.mark.skipif(not hasattr(os, "symlink"), reason="symlinks")
def test_root_that_is_a_symlink_works(tmp_path, preset):
    real = tmp_path / "real-root"
    real.mkdir()
    link = tmp_path / "link-root"
    link.symlink_to(real, target_is_directory=True)
    store = S.UserPresets(link)
    store.save(preset, "x")
    assert _files(real) == ["x.yaml"] and store.names() == ["x"]


def test_the_shipped_folder_is_refused_as_root():
    shipped = Path(os.fspath(P.shipped_dir()))
    with pytest.raises(P.PresetError, match="is the shipped presets folder"):
        S.UserPresets(shipped)
    with pytest.raises(P.PresetError, match="is the shipped presets folder"):
        S.UserPresets(shipped / "sub")


def test_the_shipped_folder_is_refused_from_the_environment(monkeypatch):
    monkeypatch.setenv("PETC_PRESETS_DIR", os.fspath(P.shipped_dir()))
    with pytest.raises(P.PresetError, match="is the shipped presets folder"):
        S.UserPresets()


# --------------------------------------------------------------------------
# list, names, delete


def test_list_skips_and_logs_bad_files(store, preset, caplog):
    store.save(preset, "good")
    root = store.root
    (root / "broken.yaml").write_text("plant: [unclosed\n", encoding="utf-8")
    (root / "latin1.yaml").write_bytes(b"name: caf\xe9\n")
    (root / "invalid.yaml").write_text(preset.to_yaml().replace("alpha: 0.0029", "alpha: 1.5"), encoding="utf-8")
    (root / "bomb.yaml").write_text("a: &a [1, 1]\nb: [*a, *a]\n", encoding="utf-8")
    (root / "huge.yaml").write_bytes(b"#" * (P.MAX_YAML_BYTES + 1))
    (root / "bad name.yaml").write_text(preset.to_yaml(), encoding="utf-8")
    (root / f"{SHIPPED}.yaml").write_text(preset.to_yaml(), encoding="utf-8")
    (root / "folder.yaml").mkdir()
    (root / "notes.txt").write_text("not a preset")
    (root / ".good.abc123.tmp").write_text("a temp file")
    with caplog.at_level(logging.WARNING, logger="server.schema.store"):
        assert store.list() == [("good", preset.description)]
    for bad in ("broken", "latin1", "invalid", "bomb", "huge", "bad name.yaml", f"{SHIPPED}.yaml", "folder.yaml"):
        assert bad in caplog.text, bad
    assert "trigger.alpha = 1.5" in caplog.text
    assert store.names() == sorted(["good", "broken", "latin1", "invalid", "bomb", "huge"])


@pytest.fixture
def reads(monkeypatch) -> list[str]:
    """The user preset files read and validated (each call of ``preset_from_file`` in the store)."""
    seen: list[str] = []
    real = S.preset_from_file

    def counted(path, **kw):
        seen.append(Path(path).stem)
        return real(path, **kw)

    monkeypatch.setattr(S, "preset_from_file", counted)
    return seen


def test_list_validates_a_file_once_and_again_only_when_it_changes(store, preset, reads):
    first = preset.model_copy(update={"description": "first version"})
    for name in ("a", "b", "c"):
        store.save(first, name)
    assert store.list() == [(n, "first version") for n in "abc"] and sorted(reads) == ["a", "b", "c"]
    reads.clear()
    assert store.list() == [(n, "first version") for n in "abc"] and reads == []  # nothing changed: nothing read
    # A save over b (a new file, same size), an edit in place of c (same inode, same size), a deletion of a.
    store.save(preset.model_copy(update={"description": "saved version"}), "b", overwrite=True)
    path_c = store.path("c")
    st = path_c.stat()
    with open(path_c, "r+", encoding="utf-8") as f:
        text = f.read()
        f.seek(0)
        f.write(text.replace("first version", "later version"))
    assert (path_c.stat().st_ino, path_c.stat().st_size) == (st.st_ino, st.st_size)
    os.utime(path_c, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # a later time, even on a coarse clock
    os.unlink(store.path("a"))
    assert store.list() == [("b", "saved version"), ("c", "later version")]
    assert sorted(reads) == ["b", "c"]
    reads.clear()
    store.save(preset, "a")  # back under a forgotten name: read again
    assert [n for n, _ in store.list()] == ["a", "b", "c"] and reads == ["a"]


def test_a_bad_file_is_logged_once_until_it_changes(store, preset, reads, caplog):
    store.save(preset, "good")
    (store.root / "invalid.yaml").write_text(preset.to_yaml().replace("alpha: 0.0029", "alpha: 1.5"), encoding="utf-8")
    with caplog.at_level(logging.WARNING, logger="server.schema.store"):
        assert store.list() == store.list() == [("good", preset.description)]
    assert caplog.text.count("trigger.alpha = 1.5") == 1 and sorted(reads) == ["good", "invalid"]
    store.save(preset, "invalid", overwrite=True)  # fixed
    assert [n for n, _ in store.list()] == ["good", "invalid"]


def test_shipped_descriptions_are_read_once_per_change(monkeypatch, tmp_path):
    from server.schema import loading as L

    folder = tmp_path / "presets"
    folder.mkdir()
    (folder / "one.yaml").write_text("description: first\n", encoding="utf-8")
    monkeypatch.setattr(L, "shipped_dir", lambda: folder)
    parsed: list[str] = []
    real = L.parse_yaml
    monkeypatch.setattr(L, "parse_yaml", lambda text, source: parsed.append(source) or real(text, source))
    assert L.list_presets() == L.list_presets() == [("one", "first")] and parsed == ["presets/one.yaml"]
    (folder / "one.yaml").write_text("description: second, longer\n", encoding="utf-8")
    assert L.list_presets() == [("one", "second, longer")] and len(parsed) == 2


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="POSIX FIFOs")
def test_a_fifo_in_the_folder_does_not_hang_list(store, preset):
    store.save(preset, "good")
    os.mkfifo(store.root / "pipe.yaml")
    assert store.list() == [("good", preset.description)]


def test_delete(store, preset):
    store.save(preset, "a")
    store.save(preset, "b")
    store.delete("a")
    assert store.names() == ["b"]
    with pytest.raises(S.PresetNotFoundError, match=r"no user preset 'a' in .*; user presets: b"):
        store.delete("a")
    with pytest.raises(S.PresetNotFoundError, match="user presets: b; did you mean b"):
        store.load("bb")


def test_error_types_are_preset_errors():
    for cls in (S.PresetNameError, S.PresetNotFoundError, S.PresetExistsError):
        assert issubclass(cls, P.PresetError)


# --------------------------------------------------------------------------
# The default folder


def test_default_root_from_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("PETC_PRESETS_DIR", str(tmp_path / "explicit"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    assert S.default_root() == tmp_path / "explicit"
    assert S.UserPresets().root == tmp_path / "explicit"

    monkeypatch.delenv("PETC_PRESETS_DIR")
    assert S.default_root() == tmp_path / "xdg" / "petc-dashboard" / "presets"

    monkeypatch.setenv("PETC_PRESETS_DIR", "")
    assert S.default_root() == tmp_path / "xdg" / "petc-dashboard" / "presets"

    monkeypatch.delenv("XDG_DATA_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert S.default_root() == tmp_path / "home" / ".local" / "share" / "petc-dashboard" / "presets"

    monkeypatch.setenv("XDG_DATA_HOME", "relative/dir")  # the XDG spec: ignore relative paths
    assert S.default_root() == tmp_path / "home" / ".local" / "share" / "petc-dashboard" / "presets"


def test_relative_root_is_fixed_at_construction(monkeypatch, tmp_path, preset):
    monkeypatch.chdir(tmp_path)
    store = S.UserPresets(Path("rel"))
    monkeypatch.chdir("/")
    store.save(preset, "x")
    assert _files(tmp_path / "rel") == ["x.yaml"]


# --------------------------------------------------------------------------
# load_any


def test_load_any_shipped_then_user_then_path(store, preset, tmp_path):
    store.save(preset, "mine")
    assert S.load_any(SHIPPED, store) == preset
    assert S.load_any(SHIPPED, None, ["trigger.alpha=0.01"]).trigger.alpha == 0.01
    assert S.load_any("mine", store).name == "mine"
    assert S.load_any("mine", store, ["trigger.alpha=0.01"]).trigger.alpha == 0.01
    f = tmp_path / "file.yaml"
    f.write_text(preset.to_yaml(), encoding="utf-8")
    assert S.load_any(str(f), store) == preset
    assert S.load_any(f, None, ["trigger.alpha=0.02"]).trigger.alpha == 0.02
    assert S.load_any(store.root / "mine.yaml", None).name == "mine"


def test_load_any_unknown_name_lists_shipped_and_user(store, preset):
    store.save(preset, "mine")
    store.save(preset, "other")
    with pytest.raises(S.PresetNotFoundError) as info:
        S.load_any("mien", store)
    msg = str(info.value)
    assert "unknown preset 'mien'" in msg
    assert all(n in msg for n in [n for n, _ in P.list_presets()])
    assert f"user (in {store.root}): mine, other" in msg
    assert "did you mean mine?" in msg
    with pytest.raises(S.PresetNotFoundError, match=r"user \(no user presets folder\): none"):
        S.load_any("mien", None)
    with pytest.raises(S.PresetNotFoundError, match="no such preset file"):
        S.load_any("missing/file.yaml", store)


def test_load_any_does_not_take_a_bad_name_as_a_user_preset(store):
    with pytest.raises(P.PresetError, match="no such preset file"):
        S.load_any("../etc/passwd.yaml", store)


def test_a_save_killed_midway_leaves_a_file_that_the_next_start_removes(tmp_path):
    """Issue 9, finding 6: `.NAME.XXXX.tmp` files of saves cut short by a kill stayed forever."""
    import signal
    import subprocess
    import sys
    import textwrap
    import time

    root = tmp_path / "user"
    writer = subprocess.Popen(
        [
            sys.executable,
            "-c",
            textwrap.dedent(f"""
        import os, time
        from server.schema.store import UserPresets
        from server.schema import load_preset
        os.fsync = lambda fd: (print("writing", flush=True), time.sleep(60))  # killed here, mid-save
        UserPresets({str(root)!r}).save(load_preset("iiwa14_hold"), "cut_short")
    """),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert writer.stdout.readline().strip() == "writing"
    finally:
        writer.send_signal(signal.SIGKILL)
        writer.wait(10)
    leftovers = [p.name for p in root.iterdir()]
    assert len(leftovers) == 1 and leftovers[0].startswith(".cut_short.") and leftovers[0].endswith(".tmp")

    store = S.UserPresets(root)
    (root / f".in_flight.{os.getpid()}.abc123.tmp").write_text("a save of this process, in progress")
    legacy_old = root / ".older.k3j2h1g0.tmp"  # written before the names carried the pid
    legacy_old.write_text("x")
    os.utime(legacy_old, (time.time() - 120, time.time() - 120))
    (root / ".fresh.k3j2h1g0.tmp").write_text("maybe a save in progress")
    (root / "kept.yaml").write_text("not a temporary file")
    removed = store.remove_leftovers()
    assert sorted(removed) == sorted([leftovers[0], legacy_old.name])
    assert sorted(p.name for p in root.iterdir()) == sorted(
        [f".in_flight.{os.getpid()}.abc123.tmp", ".fresh.k3j2h1g0.tmp", "kept.yaml"]
    )
    assert store.remove_leftovers() == []


def test_petc_serve_removes_leftovers_at_start(tmp_path):
    from ui.app import DashboardServer, ServeConfig, free_port_block

    (tmp_path / ".gone.999999999.abc.tmp").write_text("x")
    server = DashboardServer(
        P.load_preset("iiwa14_hold"), ServeConfig(port=free_port_block(4), presets_dir=tmp_path, ui=False, rerun=False)
    )
    server.start()
    server.stop()
    assert list(tmp_path.iterdir()) == []
