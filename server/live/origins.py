"""Which ``Host`` and ``Origin`` headers the dashboard answers.

The dashboard has no login: whoever can reach its ports can drive the arm.
Two browser attacks reach a loopback-only server anyway, and this module is
the one rule both the REST API (``server.live.api``) and the viser page
(``ui._viser_guard``) apply against them:

- **DNS rebinding**: a page of ``evil.example`` re-resolves its own name to
  127.0.0.1 and reads the API as same-origin. Its requests carry
  ``Host: evil.example``; so every request must name an allowed host: an IP
  address (a rebinding attacker needs a name of its own), ``localhost`` or a
  ``*.localhost`` name, the address the server is bound to, or a name the user
  allowed (``petc serve --allowed-host NAME``).
- **Cross-site requests**: any page the user visits may POST to
  ``http://127.0.0.1:8081/api/pause`` (a "simple" request needs no CORS
  preflight) or open a websocket to the page's port. A browser always says
  where such a request comes from in ``Origin``; a state-changing request or a
  websocket whose ``Origin`` is not the dashboard itself is refused (403). A
  request without ``Origin`` is not from a web page (curl, scripts, tests) and
  passes.

The dashboard's own origins are those on the request's own host name (or any
loopback name when the request is to a loopback name) with the request's own
port or one of the dashboard's ports (page, API, rerun viewer).
"""

from __future__ import annotations

import ipaddress
from collections.abc import Iterable
from dataclasses import dataclass
from urllib.parse import urlsplit

__all__ = ["OriginPolicy", "STATE_CHANGING_METHODS"]

STATE_CHANGING_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
"""HTTP methods whose ``Origin`` is checked (reads are not: a browser lets no foreign page read the answer)."""

_LOOPBACK_NAMES = frozenset({"localhost", "localhost.localdomain"})
_ANY_ADDRESS = frozenset({"", "0.0.0.0", "::"})


def _split(hostport: str) -> tuple[str, int | None] | None:
    """(lower-case host name without brackets, port or None) of ``host[:port]``; None if malformed."""
    try:
        parts = urlsplit("//" + hostport)
        host, port = parts.hostname, parts.port
    except ValueError:  # a port that is not a number, or out of range
        return None
    if not host or parts.username is not None or parts.path or parts.query or parts.fragment:
        return None
    return host.lower().rstrip("."), port


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


def _is_loopback(host: str) -> bool:
    if host in _LOOPBACK_NAMES or host.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class OriginPolicy:
    """The allowed ``Host`` names and the dashboard's own ports.

    Attributes:
        hosts: Host names allowed besides IP addresses and loopback names
            (lower case): the bound host when it is a name, and ``--allowed-host``.
        ports: The dashboard's own ports (page, API, rerun viewer); an
            ``Origin`` on one of them, on the request's host, is the dashboard.
    """

    hosts: frozenset[str] = frozenset()
    ports: frozenset[int] = frozenset()

    @classmethod
    def for_server(cls, host: str, ports: Iterable[int], allowed_hosts: Iterable[str] = ()) -> OriginPolicy:
        """The policy of a server bound to ``host`` on ``ports``, with the user's ``allowed_hosts``."""
        names = {h.strip().lower().strip("[]").rstrip(".") for h in allowed_hosts if h.strip()}
        if host not in _ANY_ADDRESS:
            names.add(host.lower().strip("[]"))
        return cls(hosts=frozenset(names), ports=frozenset(int(p) for p in ports))

    def allows_host_name(self, host: str) -> bool:
        """Whether a request may name ``host`` (lower case, no brackets) in its ``Host`` header."""
        return _is_ip(host) or _is_loopback(host) or host in self.hosts

    def host_problem(self, host_header: str | None) -> str | None:
        """Why a request with this ``Host`` header is refused, or None."""
        if not host_header:
            return "the request has no Host header"
        split = _split(host_header)
        if split is None:
            return f"Host {host_header[:100]!r} is not host[:port]"
        if not self.allows_host_name(split[0]):
            return (
                f"Host {split[0][:100]!r} is not this dashboard's: allowed are IP addresses, localhost"
                + (f", {', '.join(sorted(self.hosts))}" if self.hosts else "")
                + " (start petc serve with --allowed-host NAME to add a name)"
            )
        return None

    def origin_problem(self, origin: str | None, host_header: str | None) -> str | None:
        """Why a request from ``origin`` (its ``Origin`` header) to ``host_header`` is refused, or None.

        No ``Origin``: not a web page, allowed. Otherwise it must be the
        dashboard itself: http(s), the request's own host name (any loopback
        name for a loopback request), the request's own port or one of
        :attr:`ports`.
        """
        if origin is None:
            return None
        shown = origin[:100]
        try:
            parts = urlsplit(origin)
            o_host, o_port = parts.hostname, parts.port
        except ValueError:
            return f"Origin {shown!r} is not an origin of this dashboard"
        if parts.scheme not in ("http", "https") or not o_host or parts.path not in ("", "/"):
            return f"Origin {shown!r} is not an origin of this dashboard"
        o_host = o_host.lower().rstrip(".")
        if o_port is None:
            o_port = 443 if parts.scheme == "https" else 80
        target = _split(host_header or "")
        if target is None:
            return "the request has no valid Host header"
        t_host, t_port = target
        if t_port is None:
            t_port = 443 if parts.scheme == "https" else 80
        same_host = o_host == t_host or (_is_loopback(o_host) and _is_loopback(t_host))
        if not same_host or not (o_port == t_port or o_port in self.ports):
            return f"Origin {shown!r} is another site: only the dashboard's own pages may change its state"
        return None
