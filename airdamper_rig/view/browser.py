"""Headless Chromium (Debian's ``chromium``) driven over the DevTools protocol: load a page, read its DOM,
take a screenshot. For the live page's tests and the README figure; nothing here touches the network beyond
loopback (the flags turn off Chromium's own background traffic).

``python -m airdamper_rig.view.browser URL OUT.png [--wait-js EXPR] [--timeout S]`` saves a screenshot once
the JavaScript expression is truthy.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
from base64 import b64decode
from pathlib import Path
from typing import Any

from websockets.sync.client import connect

from airdamper_rig.view import free_local_port

CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-extensions",
    "--disable-default-apps",
    "--hide-scrollbars",
    "--remote-debugging-address=127.0.0.1",
)


class BrowserError(RuntimeError):
    """Chromium is missing, did not start, or a DevTools call failed."""


def chromium_path() -> str:
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    raise BrowserError("chromium is not installed (apt-get install chromium; it is in sysdeps.txt)")


class HeadlessChromium:
    """A fresh headless Chromium with its own profile directory; use as a context manager."""

    def __init__(self, width: int = 1500, height: int = 1100, timeout_s: float = 30.0) -> None:
        self.timeout_s = timeout_s
        self.profile = Path(tempfile.mkdtemp(prefix="airdamper_chromium_"))
        port = free_local_port()
        self.log_path = self.profile / "chromium.log"
        with open(self.log_path, "wb") as log:
            self.process = subprocess.Popen(
                [
                    chromium_path(),
                    *CHROMIUM_FLAGS,
                    f"--user-data-dir={self.profile / 'profile'}",
                    f"--remote-debugging-port={port}",
                    f"--window-size={width},{height}",
                    "about:blank",
                ],
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        self._ids = itertools.count(1)
        self._stack = contextlib.ExitStack()  # websockets wants its connection used as a context manager
        try:
            target = self._page_target(port)
            self.ws = self._stack.enter_context(
                connect(target["webSocketDebuggerUrl"], max_size=None, open_timeout=timeout_s)
            )
        except BaseException:
            self.close()
            raise

    def _page_target(self, port: int) -> dict[str, Any]:
        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise BrowserError(f"chromium exited with {self.process.returncode}: {self._log_tail()}")
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=2) as response:
                    pages = [t for t in json.load(response) if t.get("type") == "page"]
                if pages:
                    page: dict[str, Any] = pages[0]
                    return page
            except OSError:
                pass
            time.sleep(0.2)
        raise BrowserError(f"chromium's DevTools did not answer in {self.timeout_s:g} s: {self._log_tail()}")

    def _log_tail(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-1500:]
        except OSError:
            return ""

    def __enter__(self) -> HeadlessChromium:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stack.close()
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5)
        shutil.rmtree(self.profile, ignore_errors=True)

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        """One DevTools command; its result (events in between are skipped)."""
        call_id = next(self._ids)
        self.ws.send(json.dumps({"id": call_id, "method": method, "params": params}))
        deadline = time.monotonic() + self.timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise BrowserError(f"no answer to {method} in {self.timeout_s:g} s")
            reply = json.loads(self.ws.recv(timeout=remaining))
            if reply.get("id") == call_id:
                if "error" in reply:
                    raise BrowserError(f"{method}: {reply['error'].get('message', reply['error'])}")
                result: dict[str, Any] = reply.get("result", {})
                return result

    def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression in the page (JSON-serialisable values)."""
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        if "exceptionDetails" in result:
            raise BrowserError(f"{expression!r} threw: {result['exceptionDetails'].get('text', '')}")
        return result.get("result", {}).get("value")

    def open(self, url: str) -> None:
        """Navigate and wait until the document has loaded."""
        self.call("Page.navigate", url=url)
        self.wait_for("document.readyState === 'complete'", self.timeout_s)

    def wait_for(self, expression: str, timeout_s: float, interval_s: float = 0.25) -> Any:
        """Poll a JavaScript expression until it is truthy; returns it (BrowserError on timeout)."""
        deadline = time.monotonic() + timeout_s
        while True:
            value = self.evaluate(expression)
            if value:
                return value
            if time.monotonic() > deadline:
                raise BrowserError(f"{expression!r} still {value!r} after {timeout_s:g} s")
            time.sleep(interval_s)

    def screenshot(self, path: Path) -> Path:
        """A PNG of the viewport."""
        data = self.call("Page.captureScreenshot", format="png")["data"]
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b64decode(data))
        return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("url")
    parser.add_argument("out", type=Path)
    parser.add_argument("--wait-js", default="true", help="JavaScript condition to wait for before the shot")
    parser.add_argument("--timeout", type=float, default=60.0)
    args = parser.parse_args(argv)
    try:
        with HeadlessChromium() as browser:
            browser.open(args.url)
            browser.wait_for(args.wait_js, args.timeout)
            time.sleep(0.5)  # one more draw tick
            print(browser.screenshot(args.out))
    except BrowserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
