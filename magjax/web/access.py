"""Who may drive the local server: a token per launch, a Host allow-list and a same-origin check (Jupyter's
scheme).

A server on 127.0.0.1 is reachable by every page the user's browser opens. Three checks keep those pages out:

- **Host.** Every request's ``Host`` must name this server: a localhost name, the address it listens on,
  or a name given with ``--allow-host``. A DNS-rebinding page (``evil.example`` resolving to 127.0.0.1) sends
  its own name and is refused, so it cannot read the motions or the user's recorded speech.
- **Token.** ``secrets.token_urlsafe`` at each launch, printed in the URL (``/?token=...``). The first page
  load with it sets an HttpOnly, SameSite=Strict cookie (named for the port, so two servers on one machine
  keep theirs); every API route, the page and the live socket need the token (cookie, ``X-Magjax-Token``
  header, ``Authorization: token ...`` or ``?token=``). The page's own files under ``/static/`` are the
  package's and need none. A token of another launch opens nothing.
- **Origin.** A WebSocket handshake or a state-changing request (anything but GET / HEAD / OPTIONS) that
  carries an ``Origin`` must come from the page's own origin; browsers always send it there, so a foreign
  page's form post or socket is refused even before the token is looked at.

A refusal is 403 with ``{"error": "magjax: error: ..."}``: what was refused and what to do instead.
"""

from __future__ import annotations

import dataclasses
import hmac
import secrets

from aiohttp import web

LOCAL_NAMES = ("localhost", "127.0.0.1", "::1")
ANY_ADDRESS = ("", "0.0.0.0", "::")
HEADER = "X-Magjax-Token"
SAFE_METHODS = ("GET", "HEAD", "OPTIONS")


def host_name(host: str) -> str:
    """The name part of a ``Host`` header value, lower-case: ``"127.0.0.1:8000"`` -> ``"127.0.0.1"``,
    ``"[::1]:8000"`` -> ``"::1"``, ``"Example.COM"`` -> ``"example.com"``."""
    host = host.strip().lower()
    if host.startswith("["):
        return host[1:].split("]", 1)[0]
    name, sep, port = host.rpartition(":")
    if sep and port.isdigit() and ":" not in name:
        return name
    return host


def _port(host: str) -> str:
    name, sep, port = host.strip().rpartition(":")
    return port if sep and port.isdigit() and not name.endswith(":") else "80"


@dataclasses.dataclass(frozen=True)
class Access:
    """The launch's token and the ``Host`` names it answers to (lower-case, no port)."""

    token: str
    hosts: frozenset

    @classmethod
    def new(cls, bind: str = "127.0.0.1", allow_hosts=()) -> "Access":
        """A fresh token; the localhost names, ``bind`` (unless it is every interface) and ``allow_hosts``."""
        names = set(LOCAL_NAMES) | {host_name(h) for h in allow_hosts if h.strip()}
        if bind not in ANY_ADDRESS:
            names.add(host_name(bind))
        return cls(secrets.token_urlsafe(24), frozenset(names))

    def cookie(self, request: web.Request) -> str:
        """The cookie that holds the token for the port the request came to."""
        return f"magjax-token-{_port(request.host)}"

    def given(self, request: web.Request) -> tuple[str | None, str]:
        """(the token the request carries, where), from the query, a header or the cookie (in that order)."""
        if "token" in request.query:
            return request.query["token"], "query"
        if HEADER in request.headers:
            return request.headers[HEADER], "header"
        auth = request.headers.get("Authorization", "")
        if auth.lower().startswith("token "):
            return auth[6:].strip(), "header"
        if self.cookie(request) in request.cookies:
            return request.cookies[self.cookie(request)], "cookie"
        return None, ""

    def refusal(self, request: web.Request) -> str | None:
        """Why ``request`` is refused, or None when it may go on."""
        name = host_name(request.host or "")
        if name not in self.hosts:
            return (f"Host {request.host!r} is not a name of this server ({', '.join(sorted(self.hosts))}): open the URL "
                    f"magjax printed, or start it with --allow-host {name or 'NAME'} to use that name")
        if request.path.startswith("/static/"):
            return None
        if request.method not in SAFE_METHODS or request.path.startswith("/ws/"):
            origin = request.headers.get("Origin")
            if origin is not None and origin.lower() != f"{request.scheme}://{request.host}".lower():
                return (f"a request from the page at {origin} refused: only the page this server serves may upload or "
                        "stream (open the URL magjax printed)")
        token, _ = self.given(request)
        if token is None:
            return "no token: open the URL magjax printed when it started (it ends in ?token=...)"
        if not hmac.compare_digest(token.encode(), self.token.encode()):
            return ("the token is not this server's (another launch's, or mistyped): open the URL magjax printed when "
                    "it started")
        return None


def guard(access: Access):
    """aiohttp middleware: every request through ``access.refusal`` (403 with the reason); a page load that
    brought the token in its query sets the token cookie."""

    @web.middleware
    async def middleware(request, handler):
        why = access.refusal(request)
        if why is not None:
            return web.json_response({"error": f"magjax: error: {why}"}, status=403)
        response = await handler(request)
        if access.given(request)[1] == "query" and not isinstance(response, web.WebSocketResponse) and not response.prepared:
            response.set_cookie(access.cookie(request), access.token, httponly=True, samesite="Strict", path="/")
        return response

    return middleware
