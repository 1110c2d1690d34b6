"""Who may drive ``magjax view`` / ``magjax serve`` (``magjax.web.access``): each forbidden request (a foreign
Host, a foreign Origin on a post or the live socket, no token, another launch's token) is a 403 with its
reason; the printed URL's token opens the page and leaves a cookie that opens the rest."""

from __future__ import annotations

import asyncio
import subprocess
import sys
import urllib.error
import urllib.request

import pytest
from aiohttp import WSServerHandshakeError
from aiohttp.test_utils import TestClient, TestServer

from magjax.body import default_body_model
from magjax.web.access import HEADER, Access, host_name
from magjax.web.motions import MotionStore, load_view_motion
from magjax.web.server import build_app

CLIP = "1_alpha_0_3_3"


@pytest.fixture(scope="module")
def store(tiny_corpus):
    store = MotionStore()
    npz, wav = tiny_corpus / "smplxflame_30" / f"{CLIP}.npz", tiny_corpus / "wave16k" / f"{CLIP}.wav"
    store.add(load_view_motion(str(npz), default_body_model(), audio=str(wav)))
    return store


def _run(access, store, fn):
    async def go():
        async with TestClient(TestServer(build_app(store, access=access))) as client:
            return await fn(client)

    return asyncio.run(go())


async def _get(client, path, **headers):
    r = await client.get(path, headers=headers, allow_redirects=False)
    body = await r.read()
    return r.status, body, r


def test_host_names_are_read_without_their_port():
    assert host_name("127.0.0.1:8000") == "127.0.0.1" and host_name("[::1]:8000") == "::1" and host_name("[::1]") == "::1"
    assert host_name("LocalHost") == "localhost" and host_name("evil.example:80") == "evil.example"
    for bad in ("[::1]evil.example", "[::1]:80x", "localhost:80:80", "a b", "evil.example@localhost", "localhost/x", ""):
        assert host_name(bad) == "", bad  # not exactly a host and a port: no server name matches it
    access = Access.new("0.0.0.0", ["studio.lan", "10.0.0.5:9000"])
    assert {"localhost", "127.0.0.1", "::1", "studio.lan", "10.0.0.5"} == set(access.hosts)  # 0.0.0.0 itself is no name
    assert Access.new().token != Access.new().token and len(Access.new().token) >= 32


def test_every_forbidden_request_is_refused_with_its_reason(store):
    access, other = Access.new(), Access.new()

    async def fn(client):
        port = client.server.port
        ok = {HEADER: access.token}
        out = {
            "info": await _get(client, "/api/info", **ok),
            "no token": await _get(client, "/api/info"),
            "another launch": await _get(client, "/api/info", **{HEADER: other.token}),
            "rebinding host": await _get(client, "/api/motions/m0/audio", Host=f"evil.example:{port}", **ok),
            "bracket then a name": await _get(client, "/api/info", Host="[::1]evil.example", **ok),
            "two ports": await _get(client, "/api/info", Host=f"localhost:{port}:{port}", **ok),
            "page without token": await _get(client, "/"),
            "static without token": await _get(client, "/static/app.js"),
            "static, foreign host": await _get(client, "/static/app.js", Host=f"evil.example:{port}"),
        }
        post = lambda **h: client.post("/api/jobs", data={"speaker": "0"}, headers=h)
        async with post(Origin="http://evil.example", **ok) as r:
            out["foreign origin post"] = (r.status, await r.read(), r)
        async with post(Origin=f"http://127.0.0.1:{port}", **ok) as r:  # its own page: through to the handler
            out["own origin post"] = (r.status, await r.read(), r)
        async with post() as r:
            out["post without token"] = (r.status, await r.read(), r)
        drop = lambda **h: client.post("/api/avatar", data=b"glTF", headers={"X-Filename": "a.glb", **h})
        async with drop(Origin="http://evil.example", **ok) as r:  # a page elsewhere cannot swap the avatar
            out["foreign origin avatar"] = (r.status, await r.read(), r)
        async with drop() as r:
            out["avatar without token"] = (r.status, await r.read(), r)
        async with drop(**ok) as r:  # past the checks: not a humanoid, one line
            out["own avatar"] = (r.status, await r.read(), r)
        for name, headers in (("foreign origin socket", {"Origin": "http://evil.example", **ok}),
                              ("socket without token", {})):
            try:
                async with client.ws_connect("/ws/live", headers=headers):
                    out[name] = (101, b"", None)
            except WSServerHandshakeError as exc:
                out[name] = (exc.status, b"", None)
        return out

    out = _run(access, store, fn)
    assert out["info"][0] == 200 and out["static without token"][0] == 200
    reasons = {
        "no token": "no token: open the URL magjax printed",
        "another launch": "the token is not this server's",
        "rebinding host": "Host 'evil.example:",
        "bracket then a name": "Host '[::1]evil.example' is not a name of this server",
        "two ports": "is not a name of this server",
        "page without token": "no token",
        "static, foreign host": "--allow-host evil.example",
        "foreign origin post": "a request from the page at http://evil.example refused",
        "post without token": "no token",
        "foreign origin avatar": "a request from the page at http://evil.example refused",
        "avatar without token": "no token",
    }
    for name, reason in reasons.items():
        status, body, _ = out[name]
        assert status == 403 and reason in body.decode() and body.decode().startswith('{"error": "magjax: error: '), (name, body)
    assert out["own origin post"][0] == 404  # past the checks: magjax view has no generation
    assert out["own avatar"][0] == 400 and "a.glb: not a glTF binary" in out["own avatar"][1].decode()
    # every answer, refusals included, carries the page's Content-Security-Policy: nothing but this server is loaded
    for name in ("info", "page without token", "static without token", "no token"):
        policy = out[name][2].headers["Content-Security-Policy"]
        assert "default-src 'self'" in policy and "script-src 'self' 'sha256-" in policy and "object-src 'none'" in policy
    assert out["foreign origin socket"][0] == 403 and out["socket without token"][0] == 403


def test_the_printed_token_opens_the_page_and_leaves_a_cookie_for_the_rest(store):
    access = Access.new()

    async def fn(client):
        first = await _get(client, f"/?token={access.token}")
        cookie = first[2].cookies[f"magjax-token-{client.server.port}"]
        then = await _get(client, "/api/motions/m0/joints")  # the cookie alone, as the page's own fetches
        client.session.cookie_jar.clear()
        after = await _get(client, "/api/motions/m0/joints")
        return first[0], cookie, then[0], after[0]

    page, cookie, then, after = _run(access, store, fn)
    assert page == 200 and cookie.value == access.token and cookie["httponly"] and cookie["samesite"] == "Strict"
    assert then == 200 and after == 403


def test_view_prints_its_url_with_a_token_that_only_its_launch_takes(tiny_corpus):
    from magjax.testing.browser import ServerProcess

    npz = str(tiny_corpus / "smplxflame_30" / f"{CLIP}.npz")
    with ServerProcess("view", npz) as one, ServerProcess("view", npz) as two:
        assert one.token and one.token != two.token and one.url == f"{one.origin}/?token={one.token}"

        def status(url, token=None):
            req = urllib.request.Request(url, headers={HEADER: token} if token else {})
            try:
                return urllib.request.urlopen(req, timeout=30).status
            except urllib.error.HTTPError as exc:
                return exc.code

        assert status(one.url) == 200 and status(one.origin + "/api/info", one.token) == 200
        assert status(one.origin + "/api/info") == 403 and status(one.origin + "/api/info", two.token) == 403


def test_serve_and_view_help_name_the_allow_host_flag():
    for cmd in ("view", "serve"):
        res = subprocess.run([sys.executable, "-m", "magjax", cmd, "--help"], capture_output=True, text=True)
        assert res.returncode == 0 and "--allow-host" in res.stdout and "token" in res.stdout


CSP_PROBE = """
const done = arguments[arguments.length - 1], seen = [];
document.addEventListener('securitypolicyviolation', (e) => seen.push([e.violatedDirective, e.blockedURI]));
fetch('http://127.0.0.1:9/stolen').catch(() => {});
const img = new Image();
img.src = 'http://127.0.0.1:9/pixel.png';
document.head.appendChild(Object.assign(document.createElement('script'), {textContent: 'window.injected = 1'}));
setTimeout(() => done({seen, injected: window.injected === 1}), 1500);
"""


def test_the_page_loads_nothing_from_elsewhere(tiny_corpus):
    """The page runs under its Content-Security-Policy with no violation of its own (its import map allowed by hash,
    three.js and the vendored scripts from this server), and what a dropped file or an injected script would make it
    do (fetch or load an image from another origin, run an inline script) is blocked."""
    from magjax.testing.browser import ServerProcess, chromium, require_browser, wait_for

    require_browser()
    npz = str(tiny_corpus / "smplxflame_30" / f"{CLIP}.npz")
    with ServerProcess("view", npz) as server:
        driver = chromium(size=(800, 600))
        try:
            driver.get(server.url)
            wait_for(driver, "window.magjax && window.magjax.ready && window.magjax.figures.length")
            own = [e["message"] for e in driver.get_log("browser") if "Content Security Policy" in e.get("message", "")]
            got = driver.execute_async_script(CSP_PROBE)
        finally:
            driver.quit()
    assert not own, own
    directives = {d.split(" ")[0] for d, _ in got["seen"]}
    assert {"connect-src", "img-src", "script-src-elem"} <= directives, got
    assert not got["injected"]
