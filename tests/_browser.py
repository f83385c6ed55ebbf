"""A page in a real headless browser, with the standard library only: Chromium's
DevTools protocol over ``--remote-debugging-pipe`` (JSON messages, NUL-ended,
the browser reading fd 3 and writing fd 4).

``load(path)`` opens a file, waits for its load event and returns what the page
logged as errors, every request that left the page (anything but ``data:`` and
the file itself), and each ``<img>``'s ``naturalWidth``; ``screenshot=`` also
writes a PNG of the whole page.
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import pathlib
import select
import shutil
import signal
import tempfile
import time

CANDIDATES = ("/usr/bin/chromium", "chromium", "chromium-browser", "google-chrome")
#: What a test prints when it skips for want of a browser.
HOW_TO_ENABLE = ("no headless Chromium found: install it (Debian: apt-get install -y chromium chromium-driver; "
                 ".ci/run does) or set MRMJAX_CHROMIUM=/path/to/chromium")


def find() -> str | None:
    """The browser to drive: ``$MRMJAX_CHROMIUM``, else the first of :data:`CANDIDATES` found."""
    env = os.environ.get("MRMJAX_CHROMIUM")
    if env:
        return env if os.access(env, os.X_OK) else None
    for c in CANDIDATES:
        path = c if os.path.isabs(c) and os.access(c, os.X_OK) else shutil.which(c)
        if path:
            return path
    return None


class _Pipe:
    def __init__(self, binary: str, profile: str):
        to_browser_r, self._w = os.pipe()
        self._r, from_browser_w = os.pipe()
        # The browser reads fd 3 and writes fd 4. posix_spawn's dup2 actions put the pipe's ends
        # there (from copies at fds >= 10, so that no action clobbers another): no fork, no Python in a child.
        hi = [fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 10) for fd in (to_browser_r, from_browser_w)]
        null = os.open(os.devnull, os.O_RDWR | os.O_CLOEXEC)
        flags = ["--headless", "--remote-debugging-pipe", "--no-sandbox", "--disable-gpu", "--no-first-run",
                 "--no-default-browser-check", "--disable-extensions", "--hide-scrollbars",
                 f"--user-data-dir={profile}", "--window-size=1100,900", "about:blank"]
        actions = [(os.POSIX_SPAWN_DUP2, null, 0), (os.POSIX_SPAWN_DUP2, null, 1), (os.POSIX_SPAWN_DUP2, null, 2),
                   (os.POSIX_SPAWN_DUP2, hi[0], 3), (os.POSIX_SPAWN_DUP2, hi[1], 4)]
        try:
            self.pid = os.posix_spawn(binary, [binary, *flags], os.environ, file_actions=actions)
        finally:
            for fd in (*hi, null, to_browser_r, from_browser_w):
                os.close(fd)
        self._buf, self._id, self.events = b"", 0, []

    def send(self, method: str, params: dict | None = None, session: str | None = None, timeout: float = 30.0):
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        end = time.monotonic() + timeout
        while True:
            for m in self._read(end):
                if m.get("id") == self._id:
                    if "error" in m:
                        raise RuntimeError(f"{method}: {m['error']}")
                    return m.get("result", {})
                self.events.append(m)

    def wait_event(self, method: str, timeout: float = 30.0) -> dict:
        end = time.monotonic() + timeout
        while True:
            for i, m in enumerate(self.events):
                if m.get("method") == method:
                    return self.events.pop(i)
            self.events.extend(self._read(end))

    def _read(self, end: float) -> list[dict]:
        while b"\0" not in self._buf:
            left = end - time.monotonic()
            if left <= 0 or not select.select([self._r], [], [], left)[0]:
                raise TimeoutError("the browser did not answer in time")
            chunk = os.read(self._r, 1 << 20)
            if not chunk:
                raise RuntimeError("the browser closed its DevTools pipe")
            self._buf += chunk
        *msgs, self._buf = self._buf.split(b"\0")
        return [json.loads(m) for m in msgs if m]

    def close(self):
        try:
            self.send("Browser.close", timeout=5.0)
        except (RuntimeError, TimeoutError, OSError):
            pass
        end = time.monotonic() + 10.0
        while os.waitpid(self.pid, os.WNOHANG) == (0, 0):
            if time.monotonic() > end:
                os.kill(self.pid, signal.SIGKILL)
                os.waitpid(self.pid, 0)
                break
            time.sleep(0.05)
        os.close(self._w)
        os.close(self._r)


def load(path, *, screenshot=None, binary: str | None = None) -> dict:
    """Open ``path`` (an HTML file) headless; ``{"errors", "requests", "images"}``:
    console errors, uncaught exceptions and error log entries; URLs requested
    other than ``data:`` and the page itself; ``[naturalWidth, ...]`` of every ``<img>``."""
    binary = binary or find()
    if binary is None:
        raise FileNotFoundError(HOW_TO_ENABLE)
    url = pathlib.Path(path).resolve().as_uri()
    with tempfile.TemporaryDirectory(prefix="mrmjax-chromium-") as profile:
        pipe = _Pipe(binary, profile)
        try:
            target = pipe.send("Target.createTarget", {"url": "about:blank"})["targetId"]
            session = pipe.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
            for domain in ("Page", "Runtime", "Log", "Network"):
                pipe.send(f"{domain}.enable", session=session)
            pipe.send("Page.navigate", {"url": url}, session=session)
            pipe.wait_event("Page.loadEventFired")
            images = pipe.send("Runtime.evaluate", {
                "expression": "[...document.images].map(i => i.complete ? i.naturalWidth : -1)",
                "returnByValue": True}, session=session)["result"]["value"]
            if screenshot is not None:
                height = pipe.send("Runtime.evaluate", {"expression": "document.documentElement.scrollHeight",
                                                        "returnByValue": True}, session=session)["result"]["value"]
                pipe.send("Emulation.setDeviceMetricsOverride", {"width": 1100, "height": int(height),
                                                                 "deviceScaleFactor": 1, "mobile": False},
                          session=session)
                png = pipe.send("Page.captureScreenshot", {"format": "png"}, session=session)["data"]
                pathlib.Path(screenshot).write_bytes(base64.b64decode(png))
            pipe.send("Runtime.evaluate", {"expression": "0"}, session=session)  # flush pending events
        finally:
            pipe.close()
    errors, requests = [], []
    for m in pipe.events:
        p = m.get("params", {})
        if m.get("method") == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            errors.append(" ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", [])))
        elif m.get("method") == "Runtime.exceptionThrown":
            errors.append(p["exceptionDetails"].get("text", "exception"))
        elif m.get("method") == "Log.entryAdded" and p["entry"].get("level") == "error":
            errors.append(p["entry"].get("text", ""))
        elif m.get("method") == "Network.requestWillBeSent":
            u = p["request"]["url"]
            if not u.startswith("data:") and u != url:
                requests.append(u)
    return {"errors": errors, "requests": requests, "images": images}


def check_page(path, n_images: int, screenshot=None) -> dict:
    """Assert that ``path`` loads in headless Chromium without console errors or
    requests leaving the file, showing its ``n_images`` images (``naturalWidth >
    0``); skips the calling test, saying how to enable it, where no browser is found."""
    import pytest

    if find() is None:
        pytest.skip(HOW_TO_ENABLE)
    r = load(path, screenshot=screenshot)
    assert r["errors"] == [], r["errors"]
    assert r["requests"] == [], r["requests"]
    assert len(r["images"]) == n_images and all(w > 0 for w in r["images"]), r["images"]
    return r
