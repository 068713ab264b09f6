"""A recording in Rerun's web viewer in headless Chromium, as a user would open it, with a
screenshot: ``pytest -m slow tests/test_browser.py`` (``PNEUARM_SCREENSHOT`` names the PNG).

The viewer is served by the ``rerun`` of this Python's rerun-sdk (``--web-viewer --renderer
webgl``; WebGPU fails on software rendering) and loaded by Debian's ``chromium`` with
SwiftShader (``--use-angle=swiftshader --enable-unsafe-swiftshader --ignore-gpu-blocklist``),
driven over the DevTools protocol (the ``websockets`` package). The viewer needs 90-160 s on
2 cores before it draws the recording, so the page is watched in real time: a screenshot every
few seconds until the 3-D view shows the arm's links (their blue) and the plots their lines,
then once more after a pause. The check fails when the viewer logs a blueprint error (its
console) or draws nothing before the time limit.
"""

from __future__ import annotations

import base64
import io
import itertools
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

CHROMIUM_FLAGS = ("--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                  "--ignore-gpu-blocklist", "--no-first-run", "--no-default-browser-check", "--mute-audio")
BLUEPRINT_ERROR = re.compile(r"blueprint|broken reference|more than once|contents", re.I)
WINDOW = (1600, 900)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rerun_executable() -> str:
    beside = Path(sys.executable).parent / "rerun"
    found = str(beside) if beside.exists() else shutil.which("rerun")
    if found is None:
        raise RuntimeError("no rerun executable beside this Python or on the PATH (pip install rerun-sdk)")
    return found


@dataclass
class Page:
    """One DevTools session on a page: send commands, collect the console."""

    ws: object
    ids: itertools.count = field(default_factory=lambda: itertools.count(1))
    console: list[tuple[str, str]] = field(default_factory=list)

    def call(self, method: str, **params):
        n = next(self.ids)
        self.ws.send(json.dumps({"id": n, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv(timeout=120))
            if msg.get("id") == n:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self._event(msg)

    def pump(self, seconds: float) -> None:
        """Collect console messages for ``seconds`` of wall time."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                self._event(json.loads(self.ws.recv(timeout=left)))
            except TimeoutError:
                return

    def _event(self, msg: dict) -> None:
        method, p = msg.get("method"), msg.get("params", {})
        if method == "Runtime.consoleAPICalled":
            text = " ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", []))
            self.console.append((p.get("type", ""), text))
        elif method == "Log.entryAdded":
            self.console.append((p["entry"].get("level", ""), p["entry"].get("text", "")))

    def click(self, x: int, y: int) -> None:
        """A left click at page pixel (x, y)."""
        for kind in ("mousePressed", "mouseReleased"):
            self.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", clickCount=1)

    def screenshot(self) -> np.ndarray:
        from PIL import Image

        data = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def link_pixels(shot: np.ndarray, right: float = 0.38) -> int:
    """Pixels of the arm's blue links (material "link", 0.24 0.43 0.78: blue well above red)
    in the left part of the page, the 3-D view; the viewer's own chrome is grey and white."""
    left = shot[60:-60, : int(shot.shape[1] * right)].astype(int)
    return int(np.sum((left[..., 2] > left[..., 0] + 60) & (left[..., 2] > 120)))


@dataclass
class BrowserResult:
    screenshot: Path
    seconds_to_draw: float
    link_pixels: int
    console: list[tuple[str, str]]
    blueprint_errors: list[str]
    tabs: dict[str, np.ndarray] = field(default_factory=dict)  # tab name -> its screenshot


def check_recording(rrd: Path, screenshot: Path, timeout_s: float = 420.0, settle_s: float = 15.0,
                    tabs: dict[str, tuple[int, int]] | None = None) -> BrowserResult:
    """Serve ``rrd`` with the web viewer, load it in headless Chromium, save ``screenshot``;
    then click each of ``tabs`` (name -> page pixel of its tab title) and save its screenshot
    beside it (``<stem>-<name>.png``).

    Raises ``RuntimeError`` when the viewer logs a blueprint error or the 3-D view has drawn
    nothing of the arm within ``timeout_s``."""
    from websockets.sync.client import connect

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise FileNotFoundError("no chromium (Debian: apt-get install -y chromium)")
    web, grpc, devtools = free_port(), free_port(), free_port()
    procs = []
    with tempfile.TemporaryDirectory() as profile:
        try:
            viewer = subprocess.Popen([rerun_executable(), "--web-viewer", "--web-viewer-port", str(web), "--port",
                                       str(grpc), "--renderer", "webgl", str(rrd)],
                                      stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                      start_new_session=True)  # its viewer binary is a child: end the group
            procs.append(viewer)
            url = _viewer_url(viewer)
            served: list[str] = []  # rerun's own log from here on (read, so its pipe never fills)
            threading.Thread(target=lambda: served.extend(viewer.stdout), daemon=True).start()
            browser = subprocess.Popen([chromium, *CHROMIUM_FLAGS, f"--remote-debugging-port={devtools}",
                                        f"--user-data-dir={profile}", f"--window-size={WINDOW[0]},{WINDOW[1]}",
                                        "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                       start_new_session=True)
            procs.append(browser)
            target = _page_target(devtools)
            with connect(target, max_size=2**27, open_timeout=60) as ws:
                page = Page(ws)
                for domain in ("Page", "Runtime", "Log"):
                    page.call(f"{domain}.enable")
                page.call("Emulation.setDeviceMetricsOverride", width=WINDOW[0], height=WINDOW[1],
                          deviceScaleFactor=1, mobile=False)
                t0 = time.monotonic()
                page.call("Page.navigate", url=url)
                drawn, shot, final = None, None, 0
                while time.monotonic() - t0 < timeout_s:
                    page.pump(5.0)
                    shot = page.screenshot()
                    if link_pixels(shot) <= 1000:
                        continue
                    drawn = time.monotonic() - t0  # seen: look again once the rest has had time to draw
                    page.pump(settle_s)
                    shot = page.screenshot()
                    final = link_pixels(shot)
                    if final > 1000:
                        break
                    drawn = None  # a passing blue (the loading screen): keep watching
                from PIL import Image

                screenshot.parent.mkdir(parents=True, exist_ok=True)
                if shot is not None:
                    Image.fromarray(shot).save(screenshot)
                tab_shots = {}
                for name, (x, y) in (tabs or {}).items() if drawn is not None else ():
                    page.click(x, y)
                    page.pump(settle_s)
                    tab_shots[name] = page.screenshot()
                    Image.fromarray(tab_shots[name]).save(screenshot.with_name(f"{screenshot.stem}-{name}.png"))
                errors = [f"{level}: {text}" for level, text in page.console
                          if level in ("warning", "warn", "error") and BLUEPRINT_ERROR.search(text)]
                errors += [line.strip() for line in served if re.search(r"WARN|ERROR", line)
                           and BLUEPRINT_ERROR.search(line)]
                result = BrowserResult(screenshot, drawn if drawn is not None else float("nan"),
                                       final, page.console, errors, tab_shots)
        finally:  # each started in its own session: end the session's processes (rerun's binary,
            for p in reversed(procs):  # chromium's renderers) with the one started here
                _end_group(p)
    if errors:
        raise RuntimeError(f"the web viewer reports blueprint errors: {errors}")
    if drawn is None:
        raise RuntimeError(f"the web viewer drew nothing of the arm within {timeout_s:g} s "
                           f"(screenshot {screenshot}; console: {page.console[-5:]})")
    return result


def _end_group(proc: subprocess.Popen, wait_s: float = 10.0) -> None:
    """End ``proc`` and every process of the session it leads: SIGTERM, then SIGKILL to what
    is left after ``wait_s``."""
    import signal

    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            if proc.poll() is not None:  # reaped; the others are init's to reap
                try:
                    os.killpg(proc.pid, 0)
                except ProcessLookupError:
                    return
            time.sleep(0.2)
    proc.poll()


def _viewer_url(viewer: subprocess.Popen, timeout_s: float = 60.0) -> str:
    """The address rerun prints for its web viewer."""
    end = time.monotonic() + timeout_s
    for line in viewer.stdout:
        found = re.search(r"connect at (http://\S+)", line)
        if found:
            return found.group(1)
        if time.monotonic() > end:
            break
    raise RuntimeError("rerun printed no web-viewer address")


def _page_target(port: int, timeout_s: float = 60.0) -> str:
    """The DevTools websocket of the browser's first page."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=5) as r:
                pages = [t for t in json.loads(r.read()) if t.get("type") == "page"]
            if pages:
                return pages[0]["webSocketDebuggerUrl"]
        except OSError:
            pass
        time.sleep(0.5)
    raise RuntimeError(f"chromium's DevTools did not answer on port {port}")


if __name__ == "__main__":  # python tests/browser_check.py FILE.rrd OUT.png
    res = check_recording(Path(sys.argv[1]), Path(sys.argv[2]))
    print(f"drawn after {res.seconds_to_draw:.0f} s; {res.link_pixels} link pixels; wrote {res.screenshot}")
    os._exit(0)
