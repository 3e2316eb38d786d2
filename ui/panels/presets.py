"""The Presets folder: load a shipped or user preset, import / export YAML (and ROS 2 / Python), save as, the downloads and the links.

Save preset and Export YAML write the *configured* settings (what the next
reset runs). A note under them says so, and warns, naming the fields, when
those differ from the run on screen (edits typed but not yet run, or a run
retuned while it ran); the Runs tab exports a run's own settings. What they
write keeps its lineage (``server.schema.lineage``): the description names the
shipped preset it descends from and every field changed against it. A preset
loaded from elsewhere (a study point, the REST API, a run's settings) is
listed as ``loaded: <name>``, so Load preset can load it again rather than
silently replace it by the preset the list showed.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any

import viser

from server.live.session import Snapshot
from server.live.session.snapshot import unrun_changes
from server.schema import Preset, PresetError, list_presets, load_preset, preset_from_dict, preset_from_upload
from server.schema.export import DEFAULT_NODE, export_text, node_name_problem
from server.schema.lineage import TUNED_SUFFIX, changed_against, derived_description, is_shipped, shipped_preset, with_lineage
from server.schema.store import PresetExistsError, UserPresets

from .base import Panel, PanelContext

__all__ = [
    "PresetsPanel",
    "USER_PREFIX",
    "IMPORTED_PREFIX",
    "LOADED_PREFIX",
    "TUNED_SUFFIX",
    "changed_fields",
    "derived_preset",
    "new_tab_link",
    "unrun_changes",
    "writes_markdown",
]

log = logging.getLogger(__name__)

USER_PREFIX = "user: "
"""The dropdown's prefix of a user preset (the shipped ones have none)."""
IMPORTED_PREFIX = "imported: "
"""The dropdown's prefix of the preset last imported from a file (held in memory, not saved)."""
LOADED_PREFIX = "loaded: "
"""The dropdown's prefix of the preset loaded from elsewhere (a study point, REST, a run's settings) that is not in the list."""
_SHOWN_CHANGES = 6
"""A derived preset's description without a known shipped preset names at most this many changed fields."""
_SHOWN_VALUES = 4
"""The note under Save and Export names at most this many differing fields with their values."""


def _flatten(data: Any, prefix: str = "") -> dict[str, Any]:
    """A nested dict as ``{"dotted.path": leaf}`` (lists are leaves: a per-joint field is one path)."""
    if not isinstance(data, dict):
        return {prefix: data}
    out: dict[str, Any] = {}
    for k, v in data.items():
        out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    return out


def changed_fields(base: Preset, conf: Preset) -> list[str]:
    """The dotted paths whose values differ between ``base`` and ``conf`` (``name`` and ``description`` aside)."""
    a, b = _flatten(base.model_dump(mode="json")), _flatten(conf.model_dump(mode="json"))
    skip = {"name", "description"}
    return [k for k in sorted(set(a) | set(b)) if k not in skip and a.get(k) != b.get(k)]


def derived_preset(base: Preset, conf: Preset) -> Preset:
    """``conf`` as exported after loading ``base``: renamed ``<base>-tuned`` when it differs from ``base``, and
    described by its lineage (``derived from <shipped> (via ...), changed: <every field changed against it>``).

    A shipped preset exported as loaded is itself. So an exported set-up is never mistaken for the shipped
    preset it was tuned from, nor loses the link to it (a study point's, a user preset's).
    """
    changed = changed_fields(base, conf)
    if not changed and is_shipped(conf.name):
        return conf
    name = conf.name
    if changed:
        name = base.name if base.name.endswith(TUNED_SUFFIX) else base.name + TUNED_SUFFIX
    description = derived_description(conf, parent=base)
    if description is None:  # no shipped preset known behind it: the fields changed against the loaded one
        if not changed:
            return conf
        shown = ", ".join(changed[:_SHOWN_CHANGES]) + (
            f" and {len(changed) - _SHOWN_CHANGES} more" if len(changed) > _SHOWN_CHANGES else ""
        )
        description = f"derived from {base.name}, changed: {shown}"
    data = conf.model_dump(mode="json")
    data.update(name=name, description=description)
    return preset_from_dict(data, source="export")


def _fmt_value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt_value(x) for x in v[:3]) + (", ...]" if len(v) > 3 else "]")
    return str(v)


def _fields(diff: dict[str, list[Any]]) -> str:
    shown = [f"`{p}` ({_fmt_value(b)}; the run: {_fmt_value(a)})" for p, (a, b) in list(diff.items())[:_SHOWN_VALUES]]
    more = len(diff) - _SHOWN_VALUES
    return ", ".join(shown) + (f" and {more} more: {', '.join(list(diff)[_SHOWN_VALUES:])}" if more > 0 else "")


def writes_markdown(snap: Snapshot) -> str:
    """The note under Save preset and Export YAML: which settings they write, and a warning naming each
    field in which those differ from the run on screen."""
    not_run, before = unrun_changes(snap)
    run = f"run {snap.run_id}"
    if not not_run and not before:
        return f"Save preset and Export YAML write the **configured settings**: those of {run} on screen."
    md = "⚠ Save preset and Export YAML write the **configured settings**, not those of " + run + " on screen"
    if not_run:
        md += f"; they differ in {_fields(not_run)}: press **Reset** to run them"
    if before:
        md += f"; {run} ran other values before a live change while it ran: {_fields(before)}"
    return md + ". The Runs tab's **Export this run's YAML** writes a kept run's own settings."


def writes_warning(snap: Snapshot) -> str | None:
    """The warning a Save or an Export shows when what it writes differs from the run on screen (None: it does not)."""
    not_run, before = unrun_changes(snap)
    if not not_run and not before:
        return None
    diff = {**not_run, **before}
    return f"these are the configured settings, not run {snap.run_id}'s on screen: they differ in {', '.join(diff)}"


def new_tab_link(text: str, url: str) -> str:
    """An HTML link (viser's markdown renders raw HTML) that opens ``url`` in a new tab, leaving the dashboard's."""
    from html import escape

    return f'<a href="{escape(url, quote=True)}" target="_blank" rel="noopener noreferrer">{escape(text)}</a>'


class PresetsPanel(Panel):
    """The Presets folder.

    Args:
        ctx: The page's shared context.
        store: The user presets.
        rrd_bytes: Returns the current run as a rerun ``.rrd`` file, or None
            (the button is then disabled).
        rerun_url: The rerun web viewer's URL (a link), or None.
        api_url: The REST API's base URL (a link to ``api_url/docs``), or None.
        period_s: [s] Between two looks at the user presets (saved elsewhere: REST, another browser).

    Attributes:
        dropdown: The preset dropdown.
    """

    name = "presets"

    def __init__(
        self,
        ctx: PanelContext,
        *,
        store: UserPresets,
        rrd_bytes: Callable[[], bytes] | None = None,
        rerun_url: str | None = None,
        api_url: str | None = None,
        period_s: float = 0.5,
    ) -> None:
        super().__init__(ctx)
        self._store = store
        self._rrd_bytes = rrd_bytes
        self._rerun_url = rerun_url
        self._api_url = api_url
        self.period_s = period_s
        self._shipped: list[str] | None = None
        self._name_shown: str | None = None  # conf.name the dropdown last selected
        self._base: Preset | None = None  # the preset last loaded: an export differing from it is named as derived
        self._imported: Preset | None = None  # the preset last imported from a file (its dropdown option)
        self._other: Preset | None = None  # loaded elsewhere and not in the list (a study point): "loaded: <name>"
        self._writes_key: tuple[Any, ...] = ()
        self._loads_seen = -1  # the session's count of loads the dropdown last followed
        self.overwrite: viser.GuiCheckboxHandle | None = None
        self.node: viser.GuiTextHandle | None = None

    def setup(self, gui: viser.GuiApi, snap: Snapshot) -> None:
        session = self.ctx.session
        conf = snap.configured
        with self._keep(gui.add_folder("Presets")):
            opts = self._options()
            self.dropdown = gui.add_dropdown("preset", opts, initial_value=_option(conf.name, opts) or opts[0])
            self._name_shown = conf.name
            self._base = conf
            load_btn = gui.add_button("Load preset", hint="Replace all settings and reset")
            export_btn = gui.add_button("Export YAML", hint="Download the configured settings")
            self.node = gui.add_text(
                "ROS 2 node", DEFAULT_NODE, hint="The node whose ros__parameters Export ROS 2 fills (letters, digits, _)"
            )
            ros2_btn = gui.add_button(
                "Export ROS 2", hint="Download the configured settings as a ROS 2 parameter file (petc export --format ros2)"
            )
            python_btn = gui.add_button(
                "Export Python", hint="Download the configured settings as a Python dict literal (petc export --format python)"
            )
            import_btn = gui.add_upload_button(
                "Import YAML",
                mime_type=".yaml,.yml,application/x-yaml,text/yaml",
                hint="Load a preset file (checked first; a bad file changes nothing)",
            )
            save_name = gui.add_text("save as", "", hint="A name for your user preset (letters, digits, _ . -)")
            self.overwrite = gui.add_checkbox(
                "overwrite", False, hint="Replace a user preset of the same name (unticked: an existing name is refused)"
            )
            save_btn = gui.add_button("Save preset", hint="Save the configured settings as a user preset")
            self.writes_md = gui.add_markdown(writes_markdown(snap))
            npz_btn = gui.add_button("Download run .npz", hint="The run record (format of petc simulate --out)")
            rrd_btn = gui.add_button(
                "Download .rrd",
                disabled=self._rrd_bytes is None,
                hint="The run as a rerun recording" if self._rrd_bytes else "rerun telemetry is not running",
            )
            links = []
            if self._rerun_url:
                links.append(new_tab_link("Open the rerun viewer", self._rerun_url))
            if self._api_url:
                links.append(new_tab_link("REST API docs", f"{self._api_url.rstrip('/')}/docs"))
            gui.add_markdown(" · ".join(links) if links else "_rerun and the REST API are not running_")

        load_btn.on_click(lambda ev: self.load_preset(self.dropdown.value, client=ev.client))
        export_btn.on_click(lambda ev: self.export_preset(client=ev.client))
        ros2_btn.on_click(lambda ev: self.export_as("ros2", client=ev.client))
        python_btn.on_click(lambda ev: self.export_as("python", client=ev.client))
        save_btn.on_click(lambda ev: self.save_preset(save_name.value, client=ev.client))
        npz_btn.on_click(lambda ev: self.download(self.run_filename("npz"), session.export_npz, ev.client))
        if self._rrd_bytes is not None:
            rrd = self._rrd_bytes
            rrd_btn.on_click(lambda ev: self.download(self.run_filename("rrd"), rrd, ev.client))

        @import_btn.on_upload
        def _(ev: viser.GuiEvent) -> None:
            f = import_btn.value
            self.import_preset(f.name, f.content, client=ev.client)

    def sync(self, snap: Snapshot) -> None:
        """Select the preset loaded in the dropdown when a load or an import happened (here, in the Tune or
        Runs tab, over REST), listing it as ``loaded: <name>`` when it is not what the list has under its name.

        Only then: at other version changes (a slider, pause, REST) the
        user's choice in the dropdown, not yet loaded, stays selected.
        """
        conf = snap.configured
        loaded = getattr(self.ctx.session, "loaded", conf)
        loads = getattr(self.ctx.session, "loads", 0)
        if conf.name == self._name_shown and loads == self._loads_seen:
            return
        self._name_shown, self._loads_seen = conf.name, loads
        self._base = loaded if loaded.name == conf.name else conf  # loaded elsewhere (REST): the new base of "derived"
        if self._is_imported(conf.name):
            option: str | None = IMPORTED_PREFIX + conf.name
        else:
            option = _option(conf.name, self.dropdown.options)
            if not self._listed_as(option, self._base):
                self._other = self._base  # a study point, a run's settings: listed, so Load preset can load it again
                self._refresh()
                option = LOADED_PREFIX + conf.name
        if option in self.dropdown.options:
            self.dropdown.value = option

    def _listed_as(self, option: str | None, preset: Preset) -> bool:
        """Whether dropdown ``option`` (a shipped or user preset) holds ``preset``'s settings."""
        if option is None:
            return False
        try:
            listed = self._store.load(option[len(USER_PREFIX) :]) if option.startswith(USER_PREFIX) else shipped_preset(option)
        except PresetError:
            return False
        return listed is not None and not changed_against(listed, preset)

    def _is_imported(self, name: str) -> bool:
        return self._imported is not None and self._imported.name == name

    def update(self, snap: Snapshot) -> None:
        self._refresh()
        key = (snap.run_id, snap.version, len(snap.record.param_changes), id(snap.preset), id(snap.configured))
        if key != self._writes_key:
            self._writes_key = key
            md = writes_markdown(snap)
            if md != self.writes_md.content:
                self.writes_md.content = md

    # -- the options ----------------------------------------------------------------

    def _shipped_names(self) -> list[str]:
        if self._shipped is None:  # parsed once: the shipped folder does not change while we run
            self._shipped = [n for n, _ in list_presets()]
        return self._shipped

    def _options(self) -> list[str]:
        names = list(self._shipped_names())
        try:
            names += [USER_PREFIX + n for n in self._store.names()]
        except PresetError as e:  # an unreadable folder must not break the page
            log.warning("user presets: %s", e)
        if self._imported is not None:
            names.append(IMPORTED_PREFIX + self._imported.name)
        if self._other is not None:
            names.append(LOADED_PREFIX + self._other.name)
        return names

    def _refresh(self) -> None:
        """Pick up user presets saved elsewhere (the REST API, another browser)."""
        opts = tuple(self._options())
        if opts != tuple(self.dropdown.options):
            value = self.dropdown.value
            self.dropdown.options = opts
            if value in opts:
                self.dropdown.value = value

    # -- the actions ----------------------------------------------------------------

    def load_preset(self, option: str, *, client: viser.ClientHandle | None = None) -> bool:
        """Load a shipped preset (by name) or a user preset (``"user: name"``), then reset.

        ``option`` comes from the browser, and viser does not check that a
        client's dropdown value is one of the options: anything but a shipped
        name or a ``"user: "`` name (checked by the store) is refused, never
        read as a file path.
        """
        ctx = self.ctx
        option = str(option)
        try:
            if option.startswith(USER_PREFIX):
                preset = self._store.load(option[len(USER_PREFIX) :])
            elif self._imported is not None and option == IMPORTED_PREFIX + self._imported.name:
                preset = self._imported
            elif self._other is not None and option == LOADED_PREFIX + self._other.name:
                preset = self._other
            elif option in self._shipped_names():
                preset = load_preset(option)
            else:
                # Not echoed: the error line is shown to every browser.
                msg = "that preset is not in the list; choose a shipped preset or a 'user: ' one"
                raise PresetError.one(msg, source="preset")
            ctx.session.load(preset)  # refuses a run too long to hold live
        except PresetError as e:
            ctx.refuse(e, client)
            return False
        self._loaded(preset, option)
        ctx.clear_error()
        ctx.notify("Preset loaded", f"{preset.name}: {preset.description}", client)
        return True

    def import_preset(self, filename: str, content: bytes, *, client: viser.ClientHandle | None = None) -> bool:
        """Validate an uploaded YAML file and load it; a bad file changes nothing and says why.

        Returns:
            Whether the preset was loaded.
        """
        ctx = self.ctx
        try:
            preset: Preset = preset_from_upload(content, source=filename or "<upload>")
            ctx.session.load(preset)  # refuses a run too long to hold live
        except PresetError as e:
            ctx.refuse(e, client)
            return False
        self._imported = preset
        self._refresh()
        self._loaded(preset, IMPORTED_PREFIX + preset.name)
        ctx.clear_error()
        ctx.notify("Preset imported", f"{filename}: {preset.name}", client)
        return True

    def _loaded(self, preset: Preset, option: str) -> None:
        """``preset`` was loaded from dropdown ``option``: the base of "derived", and selected."""
        self._base = preset
        self._name_shown = preset.name
        self._loads_seen = getattr(self.ctx.session, "loads", 0)
        if option in self.dropdown.options:
            self.dropdown.value = option

    def exported(self, conf: Preset | None = None) -> Preset:
        """The configured settings (or ``conf``) as exported: named after the loaded preset, ``-tuned`` if they differ."""
        if conf is None:
            conf = self.ctx.session.snapshot().configured
        base = self._base if self._base is not None and self._base.name == conf.name else conf
        try:
            return derived_preset(base, conf)
        except PresetError:  # pragma: no cover - conf is valid, a new name and description keep it so
            log.warning("export: the derived preset does not validate", exc_info=True)
            return conf

    def run_filename(self, ext: str) -> str:
        """``<preset>-run<k>.<ext>`` for the current run (``-tuned`` when it differs from the loaded preset)."""
        snap = self.ctx.session.snapshot()
        return f"{self.exported(snap.preset).name}-run{snap.run_id}.{ext}"

    def export_preset(self, *, client: viser.ClientHandle | None = None) -> str:
        """Send the configured settings as ``<name>.yaml`` to the browser (``client``, or all); returns the YAML.

        Settings that differ from the loaded preset are named as derived from
        it (``iiwa14_paper-tuned.yaml``, its description naming the changed fields).
        """
        return self._send_export("yaml", None, client)

    def export_as(self, fmt: str, *, node: str | None = None, client: viser.ClientHandle | None = None) -> str | None:
        """Send the configured settings as a ROS 2 parameter file (``fmt`` "ros2", node ``node`` or the page's box:
        ``<name>.ros2.yaml``) or a Python dict literal ("python": ``<name>.py``), as ``petc export`` writes them;
        returns the text (None: a node name refused, nothing sent). ``petc simulate --preset FILE`` reads both back."""
        if fmt == "ros2":
            node = (self.node.value if node is None and self.node is not None else node or DEFAULT_NODE).strip()
            bad = node_name_problem(node)
            if bad is not None:
                self.ctx.refuse(PresetError.one(f"ROS 2 node: {bad}", source="export"), client)
                return None
            self.ctx.clear_error()
        return self._send_export(fmt, node, client)

    def _send_export(self, fmt: str, node: str | None, client: viser.ClientHandle | None) -> str:
        """The configured settings (:meth:`exported`) in ``fmt`` (``server.schema.export.export_text``) to the
        browser, with the warning when they are not the run's on screen; returns the text."""
        snap = self.ctx.session.snapshot()
        text, filename = export_text(self.exported(snap.configured), fmt, node)
        self.ctx.send(filename, text.encode("utf-8"), client)
        warning = writes_warning(snap)
        if warning is not None:
            self.ctx.notify("Exported the configured settings", f"{filename}: {warning}.", client, color="yellow")
        return text

    def save_preset(self, name: str, *, overwrite: bool | None = None, client: viser.ClientHandle | None = None) -> bool:
        """Save the configured settings as user preset ``name``; a refusal is shown.

        Args:
            overwrite: Replace an existing user preset; None: the page's "overwrite" checkbox.
        """
        ctx = self.ctx
        if overwrite is None:
            overwrite = bool(self.overwrite is not None and self.overwrite.value)
        name = name.strip()
        snap = ctx.session.snapshot()
        try:
            path = self._store.save(self.to_save(snap.configured), name, overwrite=overwrite)
        except PresetExistsError:
            msg = f"save as {name!r}: a user preset of that name exists; tick 'overwrite' and save again to replace it, or choose another name"
            ctx.refuse(PresetError.one(msg, source="save"), client)
            return False
        except PresetError as e:
            ctx.refuse(e, client)
            return False
        ctx.clear_error()
        self._refresh()
        self.dropdown.value = USER_PREFIX + name
        if self.overwrite is not None:
            self.overwrite.value = False  # one overwrite per tick
        warning = writes_warning(snap)
        if warning is None:
            ctx.notify("Preset saved", str(path), client)
        else:
            ctx.notify("Saved the configured settings", f"{path}: {warning}.", client, color="yellow")
        return True

    def to_save(self, conf: Preset) -> Preset:
        """``conf`` as Save preset writes it: its description its lineage (``derived from <shipped> (via ...),
        changed: ...``), every field changed against the shipped preset named; as it is with no shipped preset known."""
        base = self._base if self._base is not None and self._base.name == conf.name else conf
        return with_lineage(conf, base)

    def download(self, filename: str, make: Callable[[], bytes], client: viser.ClientHandle | None) -> None:
        """Send ``make()`` as ``filename``; a failure to make it is shown, the page stays alive."""
        try:
            data = make()
        except Exception as e:
            log.warning("%s: %s", filename, e)
            self.ctx.notify("Download failed", f"{filename}: {e}", client, color="red")
            return
        self.ctx.send(filename, data, client)


def _option(name: str, opts: Sequence[str]) -> str | None:
    """The dropdown option of preset ``name`` (shipped, else user), or None."""
    for cand in (name, USER_PREFIX + name):
        if cand in opts:
            return cand
    return None
