"""A headless Chromium driven over the Chrome DevTools Protocol, for tests of HTML output.

    with Browser.launch() as b:                  # None-safe: `find_chromium()` first
        b.open(path)                             # waits for the load event
        b.evaluate("document.title")             # a JavaScript expression's value
        png = b.screenshot()                     # (H, W, 3) uint8
        b.errors()                               # console errors and uncaught exceptions

Chromium comes from the Debian packages (`make browser`, or `apt-get install chromium`); the
protocol goes over a local WebSocket (websocket-client), so no driver binary is involved.
"""

from __future__ import annotations

import base64
import io
import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from urllib.request import urlopen

import numpy as np

CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
INSTALL_HINT = "install it with `make browser` (or: apt-get install -y chromium)"


def find_chromium() -> str | None:
    """The Chromium (or Chrome) executable on PATH, else None ($AGILEPE_CHROMIUM overrides)."""
    explicit = os.environ.get("AGILEPE_CHROMIUM")
    if explicit:
        return explicit if shutil.which(explicit) else None
    for name in CANDIDATES:
        found = shutil.which(name)
        if found:
            return found
    return None


class Browser:
    """One headless Chromium process and a DevTools session on its first page."""

    def __init__(self, proc: subprocess.Popen, profile: str, ws) -> None:
        self.proc, self.profile, self.ws = proc, profile, ws
        self.events: list[dict] = []
        self._id = 0

    @classmethod
    def launch(cls, binary: str | None = None, width: int = 1280, height: int = 900) -> Browser:
        """Start Chromium headless (software WebGL, no sandbox: tests run as root)."""
        import websocket

        binary = binary or find_chromium()
        if binary is None:
            raise FileNotFoundError(f"no Chromium found; {INSTALL_HINT}")
        profile = tempfile.mkdtemp(prefix="agilepe-chromium-")
        args = [
            binary,
            "--headless=new",
            "--no-sandbox",
            "--no-first-run",
            "--no-default-browser-check",
            "--disable-extensions",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--remote-debugging-port=0",
            "--remote-allow-origins=*",
            f"--user-data-dir={profile}",
            f"--window-size={width},{height}",
            "about:blank",
        ]
        proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        port_file = Path(profile) / "DevToolsActivePort"
        deadline = time.monotonic() + 30
        while not port_file.exists() or not port_file.read_text().strip():
            if proc.poll() is not None or time.monotonic() > deadline:
                proc.kill()
                shutil.rmtree(profile, ignore_errors=True)
                raise RuntimeError(f"{binary} did not start its DevTools endpoint")
            time.sleep(0.05)
        port = int(port_file.read_text().split()[0])
        with urlopen(f"http://127.0.0.1:{port}/json", timeout=10) as r:
            pages = [t for t in json.load(r) if t.get("type") == "page"]
        ws = websocket.create_connection(
            pages[0]["webSocketDebuggerUrl"], timeout=30, suppress_origin=True
        )
        b = cls(proc, profile, ws)
        for domain in ("Page", "Runtime", "Log"):
            b.send(f"{domain}.enable")
        return b

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """End the session and the browser process, and remove its profile."""
        try:
            self.ws.close()
        finally:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
            shutil.rmtree(self.profile, ignore_errors=True)

    def send(self, method: str, **params) -> dict:
        """Call a DevTools method and return its result (events met meanwhile are kept)."""
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self.events.append(msg)

    def wait_for(self, method: str, timeout: float = 30.0) -> dict:
        """The first event `method` not yet consumed, waiting up to `timeout` seconds."""
        deadline = time.monotonic() + timeout
        while True:
            for i, ev in enumerate(self.events):
                if ev.get("method") == method:
                    return self.events.pop(i)
            if time.monotonic() > deadline:
                raise TimeoutError(f"no {method} within {timeout} s")
            self.ws.settimeout(max(0.1, deadline - time.monotonic()))
            self.events.append(json.loads(self.ws.recv()))

    def open(self, path: str | os.PathLike) -> None:
        """Load a local file and wait for its load event (earlier pages' events are dropped)."""
        self._drain()
        self.events.clear()
        self.send("Page.navigate", url=Path(path).resolve().as_uri())
        self.wait_for("Page.loadEventFired")

    def evaluate(self, expression: str):
        """The value of a JavaScript expression in the page (promises awaited)."""
        r = self.send(
            "Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True
        )
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expression!r} threw: {r['exceptionDetails']}")
        return r["result"].get("value")

    def click(self, x: float, y: float) -> None:
        """A left mouse click at page coordinates (x, y), as a user's press and release."""
        for kind in ("mouseMoved", "mousePressed", "mouseReleased"):
            extra = {} if kind == "mouseMoved" else {"button": "left", "clickCount": 1}
            self.send("Input.dispatchMouseEvent", type=kind, x=x, y=y, **extra)

    def screenshot(self) -> np.ndarray:
        """(H, W, 3) uint8 pixels of the visible page."""
        from PIL import Image

        data = base64.b64decode(self.send("Page.captureScreenshot", format="png")["data"])
        return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))

    def errors(self) -> list[str]:
        """Every console error (console.error, the browser's error log entries) and uncaught
        exception seen so far, as text."""
        self._drain()
        out = []
        for ev in self.events:
            m, p = ev.get("method"), ev.get("params", {})
            if m == "Runtime.exceptionThrown":
                d = p.get("exceptionDetails", {})
                out.append(d.get("exception", {}).get("description") or d.get("text", "?"))
            elif m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                out.append(" ".join(str(a.get("value", a.get("description"))) for a in p["args"]))
            elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                out.append(p["entry"].get("text", "?"))
        return out

    def _drain(self) -> None:
        """Read the events that have already arrived."""
        self.ws.settimeout(0.2)
        try:
            while True:
                self.events.append(json.loads(self.ws.recv()))
        except Exception:  # the socket's timeout: nothing more has arrived
            pass
        finally:
            self.ws.settimeout(30)
