"""A page opened in headless Chromium (Debian's package: `make chromium`), driven over the DevTools protocol.

The protocol runs over a pipe (``--remote-debugging-pipe``: commands on fd 3, answers and events on fd 4, each
a JSON message ended by NUL), so no port and no extra client library is needed. What the page logs to its
console, the exceptions it throws and the resources it fails to load (the browser's own log) come back with
a screenshot of the whole page.
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

INSTALL = "make chromium"  # apt-get install chromium (Debian)


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


@dataclass
class PageResult:
    screenshot: bytes  # PNG of the whole page
    problems: list[str] = field(default_factory=list)  # console errors and warnings, exceptions, failed loads
    console: list[str] = field(default_factory=list)  # every console message, as "level: text"
    title: str = ""


class _Pipe:
    def __init__(self, browser: subprocess.Popen, send: int, receive: int):
        self.browser, self.send, self.receive, self.buffer, self.next_id = browser, send, receive, b"", 0
        self.events: list[dict] = []

    def message(self, deadline: float) -> dict:
        while b"\0" not in self.buffer:
            if time.monotonic() > deadline:
                raise TimeoutError("chromium did not answer in time")
            chunk = os.read(self.receive, 1 << 20)
            if not chunk:
                raise RuntimeError(f"chromium closed the DevTools pipe (exit code {self.browser.poll()})")
            self.buffer += chunk
        raw, _, self.buffer = self.buffer.partition(b"\0")
        return json.loads(raw)

    def call(self, method: str, deadline: float, session: str | None = None, **params) -> dict:
        self.next_id += 1
        command = {"id": self.next_id, "method": method, "params": params, **({"sessionId": session} if session else {})}
        os.write(self.send, json.dumps(command).encode() + b"\0")
        while True:
            message = self.message(deadline)
            if message.get("id") == self.next_id:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message.get("result", {})
            self.events.append(message)

    def wait_for(self, method: str, deadline: float) -> dict:
        for i, event in enumerate(self.events):
            if event.get("method") == method:
                return self.events.pop(i)
        while True:
            message = self.message(deadline)
            if message.get("method") == method:
                return message
            self.events.append(message)


def open_page(url: str, width: int = 1280, timeout: float = 60.0, *, height: int | None = None, settle: float = 0.0,
              flags: tuple[str, ...] = ("--disable-gpu",)) -> PageResult:
    """Load `url`, wait for its load event (and `settle` seconds more), and return its screenshot and console.

    The screenshot is of the whole page, or of the first `height` pixels. `flags`: the browser's rendering (the
    default draws without a GPU; a WebGL page needs ``--use-angle=swiftshader --enable-unsafe-swiftshader``)."""
    executable = chromium()
    assert executable, f"chromium is not installed ({INSTALL})"
    deadline = time.monotonic() + timeout
    # the browser's ends go above 3 and 4 first, so that moving them onto 3 and 4 in the child clobbers neither
    to_browser_r, to_browser_w = os.pipe()
    from_browser_r, from_browser_w = os.pipe()
    high_r, high_w = fcntl.fcntl(to_browser_r, fcntl.F_DUPFD, 10), fcntl.fcntl(from_browser_w, fcntl.F_DUPFD, 10)
    os.close(to_browser_r)
    os.close(from_browser_w)
    profile = tempfile.mkdtemp(prefix="wvn-chromium-")
    # fds 3 and 4 of the browser are the pipe's ends
    browser = subprocess.Popen(
        [executable, "--headless", "--remote-debugging-pipe", "--no-sandbox", *flags, "--no-first-run",
         "--hide-scrollbars", f"--user-data-dir={profile}", "about:blank"],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        pass_fds=(3, 4), preexec_fn=lambda: (os.dup2(high_r, 3), os.dup2(high_w, 4)))
    os.close(high_r)
    os.close(high_w)
    pipe = _Pipe(browser, to_browser_w, from_browser_r)
    try:
        target = pipe.call("Target.createTarget", deadline, url="about:blank")["targetId"]
        session = pipe.call("Target.attachToTarget", deadline, targetId=target, flatten=True)["sessionId"]
        for domain in ("Page", "Runtime", "Log"):
            pipe.call(f"{domain}.enable", deadline, session)
        pipe.call("Emulation.setDeviceMetricsOverride", deadline, session, width=width, height=height or 900,
                  deviceScaleFactor=1, mobile=False)
        pipe.call("Page.navigate", deadline, session, url=url)
        pipe.wait_for("Page.loadEventFired", deadline)
        time.sleep(settle)
        if height is None:  # the whole page
            full = pipe.call("Runtime.evaluate", deadline, session, expression="document.documentElement.scrollHeight",
                             returnByValue=True)["result"]["value"]
            pipe.call("Emulation.setDeviceMetricsOverride", deadline, session, width=width, height=int(full),
                      deviceScaleFactor=1, mobile=False)
        shot = pipe.call("Page.captureScreenshot", deadline, session, format="png")["data"]
        title = pipe.call("Runtime.evaluate", deadline, session, expression="document.title",
                          returnByValue=True)["result"]["value"]
    finally:
        os.close(to_browser_w)
        browser.terminate()
        try:
            browser.wait(10)
        except subprocess.TimeoutExpired:
            browser.kill()
        os.close(from_browser_r)
        shutil.rmtree(profile, ignore_errors=True)
    result = PageResult(base64.b64decode(shot), title=title)
    for event in pipe.events:
        method, params = event.get("method"), event.get("params", {})
        if method == "Runtime.consoleAPICalled":
            text = " ".join(str(a.get("value", a.get("description", ""))) for a in params.get("args", []))
            result.console.append(f"{params['type']}: {text}")
            if params["type"] in ("error", "warning", "assert"):
                result.problems.append(f"console.{params['type']}: {text}")
        elif method == "Runtime.exceptionThrown":
            details = params["exceptionDetails"]
            result.problems.append(f"exception: {details.get('exception', {}).get('description', details['text'])}")
        elif method == "Log.entryAdded" and params["entry"]["level"] in ("error", "warning"):
            entry = params["entry"]
            result.problems.append(f"{entry['source']} {entry['level']}: {entry['text']} {entry.get('url', '')}".rstrip())
    return result


def file_url(path: Path) -> str:
    return Path(path).resolve().as_uri()
