"""Headless Chromium for the tests, driven over the DevTools protocol on a pipe: ``--remote-debugging-pipe``
reads commands from the browser's fd 3 and writes answers and events to its fd 4, each a JSON object ended
by a NUL byte. No package and no port are needed, only Debian's ``chromium``: absent, the tests that need it
skip with how to install it (fail where ``CALIB_REQUIRE_SYSTEM=1``, tests/system.py).
"""

import base64
import contextlib
import json
import os
import select
import shutil
import signal
import subprocess
import tempfile
import time

from system import skipped_by, unavailable

NAMES = ("chromium", "chromium-browser", "google-chrome")
INSTALL = "install Debian's Chromium: sudo apt-get install chromium (.ci/run does)"
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--no-default-browser-check", "--disable-background-networking", "--disable-component-update",
         "--disable-sync", "--disable-extensions", "--disable-default-apps", "--disable-dev-shm-usage",
         "--mute-audio", "--hide-scrollbars", "--remote-debugging-pipe")


def executable() -> str:
    """Chromium's path; without one the calling test skips, saying how to install it, or fails where
    ``CALIB_REQUIRE_SYSTEM=1`` (tests/system.py); ``CALIB_SKIP_BROWSER=1`` skips it where Chromium is there."""
    skipped_by("CALIB_SKIP_BROWSER")
    found = next((path for path in map(shutil.which, NAMES) if path), None)
    if found is None:
        unavailable(f"no Chromium on PATH (looked for {', '.join(NAMES)}): {INSTALL}")
    return found


class Browser:
    """One headless Chromium, in a process group of its own (its renderers and helpers with it), with a new
    empty profile; :meth:`close` ends the group."""

    def __init__(self, *, timeout: float = 30.0):
        program = executable()
        self.timeout = timeout
        self.profile = tempfile.TemporaryDirectory(prefix="calib-chromium-")
        to_browser, self._commands = os.pipe()
        self._answers, from_browser = os.pipe()
        # the browser's fds 3 and 4 are the pipes' ends: bash moves them there (Popen keeps fd numbers; dash
        # knows only fds 0 to 9)
        script = f'exec "$0" "$@" 3<&{to_browser} 4>&{from_browser} {to_browser}<&- {from_browser}>&-'
        self.log = open(os.path.join(self.profile.name, "chromium.log"), "w+")
        self.proc = subprocess.Popen(["bash", "-c", script, program, *FLAGS,
                                      f"--user-data-dir={self.profile.name}/profile", "about:blank"],
                                     pass_fds=(to_browser, from_browser), start_new_session=True,
                                     stdin=subprocess.DEVNULL, stdout=self.log, stderr=subprocess.STDOUT)
        os.close(to_browser)
        os.close(from_browser)
        self._buffer = b""
        self._next_id = 0
        self.events: list[dict] = []

    def send(self, method: str, params: dict | None = None, *, session: str | None = None) -> dict:
        """A command's result; the events that come before it are kept in :attr:`events`."""
        self._next_id += 1
        message = {"id": self._next_id, "method": method, "params": params or {}}
        if session:
            message["sessionId"] = session
        os.write(self._commands, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + self.timeout
        while True:
            answer = self._read(deadline, method)
            if answer.get("id") == self._next_id:
                if "error" in answer:
                    raise RuntimeError(f"{method}: {answer['error']}")
                return answer.get("result", {})
            if "method" in answer:
                self.events.append(answer)

    def wait_event(self, method: str, session: str | None = None) -> dict:
        """The next event ``method`` (of ``session``), among those kept or those to come."""
        deadline = time.monotonic() + self.timeout
        while True:
            for index, event in enumerate(self.events):
                if event["method"] == method and event.get("sessionId") == session:
                    return self.events.pop(index)
            answer = self._read(deadline, method)
            if "method" in answer:
                self.events.append(answer)

    def _read(self, deadline: float, waiting_for: str) -> dict:
        while b"\0" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._answers], [], [], left)[0]:
                raise TimeoutError(f"Chromium did not answer {waiting_for} within {self.timeout} s")
            chunk = os.read(self._answers, 1 << 20)
            if not chunk:
                self.log.seek(0)
                raise RuntimeError(f"Chromium closed its pipe (exit status {self.proc.poll()}): "
                                   f"{self.log.read()[-2000:]}")
            self._buffer += chunk
        message, _, self._buffer = self._buffer.partition(b"\0")
        return json.loads(message)

    def new_page(self, width: int = 1280, height: int = 900) -> "Page":
        """A new tab (its own session storage), its network and runtime events on."""
        target = self.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = self.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        page = Page(self, session)
        for domain in ("Page", "Runtime", "Network", "Log"):
            page.send(f"{domain}.enable")
        page.send("Emulation.setDeviceMetricsOverride", {"width": width, "height": height, "deviceScaleFactor": 1,
                                                         "mobile": False})
        return page

    def close(self) -> None:
        with contextlib.suppress(OSError, RuntimeError, TimeoutError):
            self.timeout = 5.0
            self.send("Browser.close")
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGKILL)        # the group: helpers a closed browser left behind
        self.proc.wait()
        for fd in (self._commands, self._answers):
            with contextlib.suppress(OSError):
                os.close(fd)
        self.log.close()
        self.profile.cleanup()


class Page:
    """A tab of :class:`Browser`."""

    def __init__(self, browser: Browser, session: str):
        self.browser, self.session = browser, session

    def send(self, method: str, params: dict | None = None) -> dict:
        return self.browser.send(method, params, session=self.session)

    def goto(self, url: str) -> None:
        """Load ``url``, until its load event."""
        self.browser.events = [e for e in self.browser.events if not (e.get("sessionId") == self.session
                                                                      and e["method"] == "Page.loadEventFired")]
        answer = self.send("Page.navigate", {"url": url})
        if answer.get("errorText"):
            raise RuntimeError(f"{url}: {answer['errorText']}")
        self.browser.wait_event("Page.loadEventFired", self.session)

    def evaluate(self, expression: str):
        """The value of a JavaScript expression in the page (awaited if it is a promise), as JSON gives it."""
        answer = self.send("Runtime.evaluate", {"expression": expression, "returnByValue": True,
                                                "awaitPromise": True})
        if "exceptionDetails" in answer:
            raise RuntimeError(f"{expression}: {answer['exceptionDetails']}")
        return answer["result"].get("value")

    def wait_for(self, expression: str, *, timeout: float = 30.0):
        """Poll a JavaScript expression until it is truthy; its value."""
        deadline = time.monotonic() + timeout
        while True:
            value = self.evaluate(expression)
            if value:
                return value
            if time.monotonic() > deadline:
                raise AssertionError(f"the page did not reach {expression} within {timeout} s")
            time.sleep(0.1)

    def requested(self) -> list[str]:
        """Every URL this tab has asked for so far (the Network domain's requestWillBeSent)."""
        return [event["params"]["request"]["url"] for event in self.browser.events
                if event.get("sessionId") == self.session and event["method"] == "Network.requestWillBeSent"]

    def console_errors(self) -> list[str]:
        """What the page logged as errors, its uncaught exceptions, and the browser's errors about it (a
        Content-Security-Policy refusal, a failed request)."""
        out = []
        for event in self.browser.events:
            if event.get("sessionId") != self.session:
                continue
            if event["method"] == "Runtime.exceptionThrown":
                out.append(json.dumps(event["params"]["exceptionDetails"])[:500])
            elif event["method"] == "Runtime.consoleAPICalled" and event["params"]["type"] == "error":
                out.append(" ".join(str(a.get("value", a.get("description"))) for a in event["params"]["args"]))
            elif event["method"] == "Log.entryAdded" and event["params"]["entry"]["level"] == "error":
                out.append(event["params"]["entry"]["text"])
        return out

    def screenshot(self, path) -> None:
        """The whole page (not only the window) as a PNG."""
        size = self.send("Page.getLayoutMetrics")["cssContentSize"]
        clip = {"x": 0, "y": 0, "width": size["width"], "height": size["height"], "scale": 1}
        data = self.send("Page.captureScreenshot", {"format": "png", "clip": clip, "captureBeyondViewport": True})
        with open(path, "wb") as fh:
            fh.write(base64.b64decode(data["data"]))


@contextlib.contextmanager
def chromium():
    browser = Browser()
    try:
        yield browser
    finally:
        browser.close()
