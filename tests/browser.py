"""Headless Chromium driven over the Chrome DevTools Protocol, for the report.html tests.

Chromium is the system's (Debian's ``chromium``); nothing here downloads a browser. Where none
is found the tests skip naming the reason, unless the environment variable ``REQUIRE_VAR``
(``.ci/run`` sets it) says a browser must be there, and then they fail.
"""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

import pytest

#: Set to 1 (``.ci/run`` does) to make a missing Chromium a test failure instead of a skip.
REQUIRE_VAR = "QFP_REQUIRE_CHROMIUM"
#: Executable names looked for on PATH, in order.
NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
#: The launch flags (headless, no sandbox for root, no GPU, nothing fetched from outside).
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--window-size=1400,1000", "--hide-scrollbars")


def find_chromium() -> str:
    """The Chromium executable, or skip (fail under ``REQUIRE_VAR=1``) naming why not."""
    for name in NAMES:
        path = shutil.which(name)
        if path:
            break
    else:
        path = None
    problem = None
    if path is None:
        problem = f"no Chromium found (looked for {', '.join(NAMES)} on PATH)"
    else:
        try:
            import websocket  # noqa: F401  (websocket-client, in the test extra)
        except ImportError:
            problem = "websocket-client is not installed (pip install -e '.[test]')"
    if problem is not None:
        if os.environ.get(REQUIRE_VAR) == "1":
            pytest.fail(f"{problem}, and {REQUIRE_VAR}=1 requires the browser tests to run")
        pytest.skip(problem)
    return path


class Page:
    """One browser page: send CDP commands, keep every event they bring."""

    def __init__(self, executable: str, timeout_s: float = 60.0) -> None:
        import websocket

        self.timeout_s = timeout_s
        self._profile = tempfile.mkdtemp(prefix="qfp-chromium-")
        # stderr into a file, not a pipe: nobody drains a pipe, and a full one stalls Chromium
        self._log = Path(self._profile) / "stderr.txt"
        with open(self._log, "w") as log:
            self._proc = subprocess.Popen(
                [executable, *FLAGS, f"--user-data-dir={self._profile}/profile",
                 "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0",
                 "about:blank"], stdout=subprocess.DEVNULL, stderr=log)
        port = self._port()
        deadline = time.monotonic() + timeout_s
        target = None
        while target is None:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
                pages = [t for t in json.load(r) if t.get("type") == "page"]
            target = pages[0] if pages else None
            if target is None and time.monotonic() > deadline:
                raise RuntimeError("Chromium opened no page")
            time.sleep(0.1)
        self._ws = websocket.create_connection(target["webSocketDebuggerUrl"],
                                               timeout=timeout_s, suppress_origin=True)
        self._id = 0
        self.events: list[dict[str, Any]] = []
        for domain in ("Page", "Runtime", "Log", "Network"):
            self.send(f"{domain}.enable")

    def _port(self) -> int:
        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline:
            text = self._log.read_text(errors="replace")
            found = re.search(r"DevTools listening on ws://127\.0\.0\.1:(\d+)/", text)
            if found:
                return int(found.group(1))
            if self._proc.poll() is not None:
                raise RuntimeError(f"Chromium exited with {self._proc.returncode}: "
                                   f"{text[-500:]}")
            time.sleep(0.05)
        raise RuntimeError("Chromium did not open its DevTools port")

    def send(self, method: str, **params: Any) -> dict[str, Any]:
        self._id += 1
        self._ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            msg = json.loads(self._ws.recv())
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self.events.append(msg)

    def evaluate(self, expression: str) -> Any:
        result = self.send("Runtime.evaluate", expression=expression, returnByValue=True,
                           awaitPromise=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def open(self, path: Path, ready: str) -> None:
        """Load a local file and wait until the JavaScript ``ready`` is true."""
        self.send("Page.navigate", url=path.resolve().as_uri())
        deadline = time.monotonic() + self.timeout_s
        while not self.evaluate(f"Boolean({ready})"):
            if time.monotonic() > deadline:
                raise RuntimeError(f"page not ready after {self.timeout_s} s: {ready}")
            time.sleep(0.1)

    def screenshot(self, path: Path) -> Path:
        data = self.send("Page.captureScreenshot", format="png")["data"]
        path.write_bytes(base64.b64decode(data))
        return path

    def errors(self) -> list[str]:
        """Console errors, uncaught exceptions and error log entries seen so far."""
        out = []
        for e in self.events:
            p = e.get("params", {})
            if e.get("method") == "Runtime.exceptionThrown":
                out.append(json.dumps(p.get("exceptionDetails", {}))[:400])
            elif e.get("method") == "Runtime.consoleAPICalled" and p.get("type") == "error":
                out.append(" ".join(str(a.get("value", a.get("description")))
                                    for a in p.get("args", [])))
            elif e.get("method") == "Log.entryAdded" and p["entry"].get("level") == "error":
                out.append(p["entry"].get("text", ""))
        return out

    def requested_urls(self) -> list[str]:
        return [e["params"]["request"]["url"] for e in self.events
                if e.get("method") == "Network.requestWillBeSent"]

    def close(self) -> None:
        try:
            self._ws.close()
        finally:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
            shutil.rmtree(self._profile, ignore_errors=True)
