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

- **What the page may load.** Every response carries a Content-Security-Policy (``page_policy``): scripts, styles,
  fetches and the live socket from this server only (and the page's one inline script, the import map, by its
  hash), images and fetched data also from ``blob:`` / ``data:`` (three.js decodes an avatar's embedded textures
  so). A dropped avatar whose file names a URL cannot make the browser call out.

A refusal is 403 with ``{"error": "magjax: error: ..."}``: what was refused and what to do instead.
"""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import hmac
import re
import secrets

from aiohttp import web

LOCAL_NAMES = ("localhost", "127.0.0.1", "::1")
ANY_ADDRESS = ("", "0.0.0.0", "::")
HEADER = "X-Magjax-Token"
SAFE_METHODS = ("GET", "HEAD", "OPTIONS")


_BRACKETED = re.compile(r"\[([0-9a-f:.]+)\](?::[0-9]{1,5})?")
_NAMED = re.compile(r"([a-z0-9._-]+)(?::[0-9]{1,5})?")


def host_name(host: str) -> str:
    """The name part of a ``Host`` header value, lower-case: ``"127.0.0.1:8000"`` -> ``"127.0.0.1"``,
    ``"[::1]:8000"`` -> ``"::1"``, ``"Example.COM"`` -> ``"example.com"``; ``""`` for anything that is not exactly a
    host and an optional port (``"[::1]evil.example"``, ``"a b"``, ``"x:80:80"``), which no server name matches."""
    host = host.strip().lower()
    m = _BRACKETED.fullmatch(host) or _NAMED.fullmatch(host)
    return m.group(1) if m else ""


def _configured(name: str) -> str:
    """A name given on the command line (``--allow-host``, the bind address): a bare IPv6 address as it is."""
    name = name.strip().lower()
    return name if re.fullmatch(r"[0-9a-f:.]+", name) and name.count(":") >= 2 else host_name(name)


def _port(host: str) -> str:
    name, sep, port = host.strip().rpartition(":")
    return port if sep and port.isdigit() and not name.endswith(":") else "80"


@dataclasses.dataclass(frozen=True)
class Access:
    """The launch's token and the ``Host`` names it answers to (lower-case, no port)."""

    token: str
    hosts: frozenset

    @classmethod
    def new(cls, bind: str = "127.0.0.1", allow_hosts=()) -> Access:
        """A fresh token; the localhost names, ``bind`` (unless it is every interface) and ``allow_hosts``."""
        names = set(LOCAL_NAMES) | {_configured(h) for h in allow_hosts}
        if bind not in ANY_ADDRESS:
            names.add(_configured(bind))
        return cls(secrets.token_urlsafe(24), frozenset(names - {""}))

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


def page_policy(index_html: str) -> str:
    """The Content-Security-Policy of the page at ``index_html`` (a template: ``{host}`` is the request's Host, for
    the live socket): its inline import map allowed by its SHA-256, everything else from this server (module
    docstring)."""
    with open(index_html, encoding="utf-8") as fh:
        page = fh.read()
    hashes = " ".join(f"'sha256-{base64.b64encode(hashlib.sha256(body.encode()).digest()).decode()}'"
                      for body in re.findall(r"<script type=\"importmap\">(.*?)</script>", page, re.S))
    return ("default-src 'self'; script-src 'self' " + hashes + "; style-src 'self'; img-src 'self' blob: data:; "
            "connect-src 'self' ws://{host} blob: data:; media-src 'self' blob:; object-src 'none'; base-uri 'none'; "
            "form-action 'self'; frame-ancestors 'none'")


def guard(access: Access, policy: str | None = None):
    """aiohttp middleware: every request through ``access.refusal`` (403 with the reason); a page load that
    brought the token in its query sets the token cookie; every response carries ``policy`` (``page_policy``)."""

    @web.middleware
    async def middleware(request, handler):
        why = access.refusal(request)
        if why is not None:
            response = web.json_response({"error": f"magjax: error: {why}"}, status=403)
        else:
            response = await handler(request)
            if access.given(request)[1] == "query" and not isinstance(response, web.WebSocketResponse) and not response.prepared:
                response.set_cookie(access.cookie(request), access.token, httponly=True, samesite="Strict", path="/")
        if policy is not None and not response.prepared:
            response.headers["Content-Security-Policy"] = policy.replace("{host}", request.host if why is None else "localhost")
        return response

    return middleware
