"""Who may steer the experiment from the web page: the session token and the page's own origin.

A control request must come from a page this server served (its ``Origin`` header is one of
this server's own origins) and carry the session token (the ``X-Kobot-Token`` header),
compared in constant time.  Anything else is refused (HTTP 403) and counted by kind; each
kind is logged once, the first time, never once per request, and never with a token in it.
Stdlib only (docs/arena.md, "The token and who may steer").
"""

from __future__ import annotations

import contextlib
import hmac
import ipaddress
import logging
import re
import socket
from collections import Counter
from collections.abc import Iterable

log = logging.getLogger("kobot.arena.web")

TOKEN_HEADER = "X-Kobot-Token"
#: refusal kinds and what each means (the one log line says it)
REFUSALS = {
    "no-origin": "no Origin header (only a page this server served may steer)",
    "bad-origin": "from another origin (a page this server did not serve)",
    "no-token": "without the session token",
    "bad-token": "with a wrong session token",
    "no-control": "control is not available in this view (watch, replay or rehearsal)",
    "bad-request": "not a valid control request",
    "viewer-bad-origin": "from another origin (a page this server did not serve)",
}
_LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")
_HOSTNAME = re.compile(r"(?!-)[A-Za-z0-9-]{1,63}(?<!-)(\.(?!-)[A-Za-z0-9-]{1,63}(?<!-))*\.?", re.ASCII)


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a name or an address) is this machine's loopback interface only."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def is_wildcard(host: str) -> bool:
    """Whether ``host`` means every interface (``0.0.0.0``, ``::`` or empty)."""
    return host in ("", "0.0.0.0", "::", "[::]")


def url_host(host: str) -> str:
    """``host`` as it appears in a URL (an IPv6 address in brackets)."""
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


def own_names(host: str) -> set[str]:
    """The names a browser may use for a server bound to ``host`` (as in a URL's host part)."""
    names = {url_host(host)} if not is_wildcard(host) else set()
    if is_loopback(host) or is_wildcard(host):
        names.update(_LOOPBACK_NAMES)
    if is_wildcard(host):
        hostname = socket.gethostname()
        names.update({hostname, socket.getfqdn()})
        for name in (hostname, socket.getfqdn()):
            with contextlib.suppress(OSError):
                names.update(url_host(str(info[4][0])) for info in socket.getaddrinfo(name, None))
        names.add(outward_address())
    names.discard("")
    return names


def outward_address() -> str:
    """This machine's address on its default route ("" if none); a UDP connect sends nothing."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))  # TEST-NET-1: never routed anywhere, only looked up
            return str(s.getsockname()[0])
        except OSError:
            return ""


class Guard:
    """Checks control requests against the token and this server's origins; counts refusals."""

    def __init__(self, token: str, host: str, port: int, extra_origins: Iterable[str] = ()) -> None:
        self._token = token.encode()
        self.origins = frozenset({f"http://{name}:{port}" for name in own_names(host)} | set(extra_origins))
        self.refused: Counter[str] = Counter()

    def check(self, origin: str | None, token: str | None) -> str | None:
        """None if the request may steer, else the refusal kind (a key of :data:`REFUSALS`)."""
        if not origin:
            return "no-origin"
        if origin not in self.origins:
            return "bad-origin"
        if not token:
            return "no-token"
        if not hmac.compare_digest(token.encode("utf-8", "replace"), self._token):
            return "bad-token"
        return None

    def origin_ok(self, origin: str | None) -> bool:
        """For the read-only stream: a browser's Origin must be ours; a non-browser sends none."""
        return not origin or origin in self.origins

    def refuse(self, kind: str, what: str = "control request") -> None:
        """Count a refusal; log it the first time this kind happens (never the token)."""
        self.refused[kind] += 1
        if self.refused[kind] == 1:
            log.warning(
                "web view: refused a %s %s (HTTP 403); further refusals of this kind are counted "
                "(stats refused_%s), not logged",
                what,
                REFUSALS.get(kind, kind),
                kind,
            )


def parse_web_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6; ``:PORT`` or ``PORT`` alone: loopback) -> (host, port).

    ValueError with a one-line reason otherwise; PORT 0 picks a free port.
    """
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "", text
    host = host.strip()
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        raise ValueError(f"--web {text!r}: write an IPv6 address in brackets, [ADDRESS]:PORT")
    if not (port.isascii() and port.isdigit()) or not 0 <= int(port) <= 65535:
        raise ValueError(f"--web {text!r}: expected HOST:PORT with PORT 0..65535")
    if host and not _HOSTNAME.fullmatch(host):
        try:
            ipaddress.ip_address(host)
        except ValueError:
            raise ValueError(f"--web {text!r}: {host!r} is neither an IP address nor a host name") from None
    return host or "127.0.0.1", int(port)
