"""What the browser tests do to the page alike: a DOM click, a tab selected, the generous timeout they share."""

from __future__ import annotations

SLOW_MS = 120_000
"""[ms] A shared, loaded machine renders the page in software: generous timeouts."""


def click(el, timeout_ms: int = SLOW_MS) -> None:
    """A click as the page handles it (a DOM click: Playwright's pointer checks time out on a loaded machine)."""
    el.wait_for(timeout=timeout_ms)
    el.evaluate("e => e.click()")


def select_tab(page, name: str) -> None:
    """Show the side panel's tab ``name`` (no click when it is shown already: a click would not change it)."""
    tab = page.get_by_role("tab", name=name)
    tab.wait_for(timeout=SLOW_MS)
    if tab.get_attribute("aria-selected") != "true":
        tab.click(timeout=SLOW_MS)
