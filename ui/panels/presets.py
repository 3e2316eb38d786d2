"""The Presets folder: load a shipped or user preset, import / export YAML, save as, the downloads and the links."""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence

import viser

from server.live.session import Snapshot
from server.schema import Preset, PresetError, list_presets, load_preset, preset_from_upload
from server.schema.store import UserPresets

from .base import Panel, PanelContext

__all__ = ["PresetsPanel", "USER_PREFIX"]

log = logging.getLogger(__name__)

USER_PREFIX = "user: "
"""The dropdown's prefix of a user preset (the shipped ones have none)."""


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

    def setup(self, gui: viser.GuiApi, snap: Snapshot) -> None:
        session = self.ctx.session
        conf = snap.configured
        with self._keep(gui.add_folder("Presets")):
            opts = self._options()
            self.dropdown = gui.add_dropdown("preset", opts, initial_value=_option(conf.name, opts) or opts[0])
            self._name_shown = conf.name
            load_btn = gui.add_button("Load preset", hint="Replace all settings and reset")
            export_btn = gui.add_button("Export YAML", hint="Download the configured settings")
            import_btn = gui.add_upload_button(
                "Import YAML",
                mime_type=".yaml,.yml,application/x-yaml,text/yaml",
                hint="Load a preset file (checked first; a bad file changes nothing)",
            )
            save_name = gui.add_text("save as", "", hint="A name for your user preset (letters, digits, _ . -)")
            save_btn = gui.add_button("Save preset", hint="Save the configured settings as a user preset")
            npz_btn = gui.add_button("Download run .npz", hint="The run record (format of petc simulate --out)")
            rrd_btn = gui.add_button(
                "Download .rrd",
                disabled=self._rrd_bytes is None,
                hint="The run as a rerun recording" if self._rrd_bytes else "rerun telemetry is not running",
            )
            links = []
            if self._rerun_url:
                links.append(f"[Open the rerun viewer]({self._rerun_url})")
            if self._api_url:
                links.append(f"[REST API docs]({self._api_url.rstrip('/')}/docs)")
            gui.add_markdown(" · ".join(links) if links else "_rerun and the REST API are not running_")

        load_btn.on_click(lambda ev: self.load_preset(self.dropdown.value, client=ev.client))
        export_btn.on_click(lambda ev: self.export_preset(client=ev.client))
        save_btn.on_click(lambda ev: self.save_preset(save_name.value, client=ev.client))
        npz_btn.on_click(lambda ev: self.download("run.npz", session.export_npz, ev.client))
        if self._rrd_bytes is not None:
            rrd = self._rrd_bytes
            rrd_btn.on_click(lambda ev: self.download("run.rrd", rrd, ev.client))

        @import_btn.on_upload
        def _(ev: viser.GuiEvent) -> None:
            f = import_btn.value
            self.import_preset(f.name, f.content, client=ev.client)

    def sync(self, snap: Snapshot) -> None:
        """Select the configured preset in the dropdown when its name changed (a load, an import).

        Only then: at other version changes (a slider, pause, REST) the
        user's choice in the dropdown, not yet loaded, stays selected.
        """
        conf = snap.configured
        if conf.name == self._name_shown:
            return
        self._name_shown = conf.name
        option = _option(conf.name, self.dropdown.options)
        if option is not None:
            self.dropdown.value = option

    def update(self, snap: Snapshot) -> None:
        self._refresh()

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
        ctx.clear_error()
        ctx.notify("Preset imported", f"{filename}: {preset.name}", client)
        return True

    def export_preset(self, *, client: viser.ClientHandle | None = None) -> str:
        """Send the configured settings as ``<name>.yaml`` to the browser (``client``, or all); returns the YAML."""
        session = self.ctx.session
        text = session.export_yaml()
        self.ctx.send(f"{session.snapshot().configured.name}.yaml", text.encode("utf-8"), client)
        return text

    def save_preset(self, name: str, *, client: viser.ClientHandle | None = None) -> bool:
        """Save the configured settings as user preset ``name``; a refusal is shown."""
        ctx = self.ctx
        try:
            path = self._store.save(ctx.session.snapshot().configured, name.strip())
        except PresetError as e:
            ctx.refuse(e, client)
            return False
        ctx.clear_error()
        self._refresh()
        self.dropdown.value = USER_PREFIX + name.strip()
        ctx.notify("Preset saved", str(path), client)
        return True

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
