"""A real browser and a real server for the page's tests and its latency benchmark.

``chromium`` drives the system's Chromium (Debian's ``chromium`` and ``chromium-driver`` packages) headless
through selenium, WebGL on SwiftShader (software), the microphone optionally replaced by a wav
(Chromium's fake capture device, which plays the file in real time, looping). ``ServerProcess`` runs
``magjax view`` / ``magjax serve`` in a subprocess on a free port, as a user would, and stops it with
SIGINT (Ctrl-C) at the end.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time

INSTALL = ("bash scripts/install_chromium.sh (as root: apt-get install chromium chromium-driver on Debian, "
           "chromium-browser chromium-chromedriver on Ubuntu), then rerun")
#: set (to anything but 0) by the README's test command and CI: a browser test that cannot run fails instead of skipping
REQUIRE = "MAGJAX_REQUIRE_BROWSER"


def browser_required() -> bool:
    """Whether this run must run the browser tests (``$MAGJAX_REQUIRE_BROWSER`` set, not "0")."""
    return os.environ.get(REQUIRE, "0") not in ("", "0")


def missing_browser() -> str | None:
    """Why the browser tests cannot run here (a line that says how to fix it), or None."""
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed: pip install selenium (the dev extra)"
    if not (shutil.which("chromium") or shutil.which("chromium-browser")):
        return f"no Chromium on PATH: {INSTALL}"
    if not shutil.which("chromedriver"):
        return f"no chromedriver on PATH: {INSTALL}"
    return None


def require_browser() -> None:
    """For a browser test's fixture: return when Chromium can run; else skip with ``missing_browser``'s line,
    or fail with it when the run requires the browser (``browser_required``)."""
    import pytest

    reason = missing_browser()
    if reason and browser_required():
        pytest.fail(f"{reason} (the browser tests must run here: ${REQUIRE} is set)", pytrace=False)
    if reason:
        pytest.skip(reason)


def chromium(*, fake_audio: str | None = None, size: tuple[int, int] = (1200, 800)):
    """A headless Chromium under selenium (the caller quits it). ``fake_audio``: a wav that the fake
    microphone plays (getUserMedia is granted without asking)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium") or shutil.which("chromium-browser")
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--autoplay-policy=no-user-gesture-required",
                f"--window-size={size[0]},{size[1]}", "--use-fake-ui-for-media-stream"):
        opts.add_argument(arg)
    if fake_audio is not None:
        opts.add_argument("--use-fake-device-for-media-stream")
        opts.add_argument(f"--use-file-for-fake-audio-capture={os.path.abspath(fake_audio)}")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(options=opts, service=Service(executable_path=shutil.which("chromedriver")))


def wait_for(driver, script: str, timeout: float = 30.0, every: float = 0.1):
    """Run the JavaScript ``script`` (an expression) until it is truthy; its value, or TimeoutError with
    the page's console and error line."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = driver.execute_script(f"return ({script});")
        if value:
            return value
        time.sleep(every)
    console = [e.get("message") for e in driver.get_log("browser")][-10:]
    error = driver.execute_script("const e = document.getElementById('error'); return e ? e.textContent : null;")
    raise TimeoutError(f"{script!r} still false after {timeout:g} s; page error: {error!r}; console: {console}")


#: XLA flags the suite sets (tests/conftest.py) that a user's server runs without, so ``magjax serve`` in a
#: subprocess runs as theirs does: the compile-fast ones cost slow code (at them the tiny run streams at ~2.4x
#: real time alone, and falls behind beside the suite's other worker and Chromium; without them ~6x), and the
#: eight forced host devices add threads whose allocator arenas settle over the first minutes of a live
#: stream (RSS +8 MB over 7 minutes, flat after), which a server's memory test would read as growth
SUITE_ONLY_FLAGS = ("--xla_backend_optimization_level=", "--xla_cpu_use_fusion_emitters=",
                    "--xla_force_host_platform_device_count=")


def server_env(env: dict | None = None) -> dict:
    """This process's environment updated with ``env``, ``SUITE_ONLY_FLAGS`` left out of ``XLA_FLAGS``."""
    out = {**os.environ, **(env or {})}
    if "XLA_FLAGS" in out:
        out["XLA_FLAGS"] = " ".join(f for f in out["XLA_FLAGS"].split() if not f.startswith(SUITE_ONLY_FLAGS))
    return out


class ServerProcess:
    """``magjax ARGS... --port 0`` in a subprocess (``server_env``): ``url`` (the printed one, its token included),
    ``origin`` (``http://host:port``) and ``token`` once it listens; ``stop()`` sends SIGINT and returns (exit
    status, stderr)."""

    def __init__(self, *args: str, timeout: float = 300.0, env: dict | None = None):
        self.proc = subprocess.Popen([sys.executable, "-m", "magjax", *args, "--port", "0"], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, env=server_env(env))
        self.stderr: list[str] = []
        threading.Thread(target=lambda: self.stderr.extend(self.proc.stderr), daemon=True).start()
        end = time.monotonic() + timeout
        self.url = self.origin = self.token = None
        while time.monotonic() < end:
            line = self.proc.stdout.readline()
            if not line:
                break
            if m := re.search(r"((http://[^/\s]+)/\?token=([\w-]+))", line):
                self.url, self.origin, self.token = m.groups()
                break
        if self.url is None:
            self.proc.kill()
            self.proc.wait()
            raise RuntimeError(f"magjax {' '.join(args)} did not start: {''.join(self.stderr)[-2000:]}")

    def stop(self, timeout: float = 60.0) -> tuple[int, str]:
        """Ctrl-C (SIGINT) the server, killing it after ``timeout`` s: (its exit status, all it wrote to stderr)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        time.sleep(0.1)
        return self.proc.returncode, "".join(self.stderr)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
