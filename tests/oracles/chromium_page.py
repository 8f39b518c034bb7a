"""Loads an HTML file in headless Chromium through the DevTools protocol and reports what
the browser saw, for tests/report_cli.rs.

The browser is driven over --remote-debugging-pipe (NUL-separated JSON on file descriptors 3
and 4), so no websocket client or network port is needed. Collected while the page loads
and for a moment after: console calls of type error/assert (Runtime.consoleAPICalled),
uncaught exceptions (Runtime.exceptionThrown), log entries of level error (Log.entryAdded:
failed resource loads, blocked requests, ...) and every request other than the page itself
(Network.requestWillBeSent; a self-contained page makes none). Then a screenshot of the
whole page (height capped) is written as PNG.

stdin: {"html": PATH, "png": PATH, "chromium": "chromium", "width": 1400, "clip": [TOP, HEIGHT]}
(clip optional: by default the whole page, its height capped)
stdout: {"title", "console_errors", "exceptions", "log_errors", "requests", "png": {bytes,
width, height, nonzero_fraction}, "content_height"}
"""
import base64
import json
import os
import pathlib
import select
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import zlib

MAX_SHOT_HEIGHT = 16000


class Browser:
    def __init__(self, exe, profile):
        to_browser_r, to_browser_w = os.pipe()
        from_browser_r, from_browser_w = os.pipe()
        # Move the child's ends above the standard numbers so the dup2 below never aliases.
        hi_r = os.dup2(to_browser_r, 20)
        hi_w = os.dup2(from_browser_w, 21)
        os.close(to_browser_r)
        os.close(from_browser_w)

        def child_fds():
            os.dup2(hi_r, 3)
            os.dup2(hi_w, 4)

        args = [
            exe,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--no-default-browser-check",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--disable-extensions",
            "--disable-dev-shm-usage",
            "--hide-scrollbars",
            f"--user-data-dir={profile}",
            "--remote-debugging-pipe",
            "about:blank",
        ]
        self.proc = subprocess.Popen(
            args,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            preexec_fn=child_fds,
            pass_fds=(3, 4, hi_r, hi_w),
        )
        os.close(hi_r)
        os.close(hi_w)
        self.w = to_browser_w
        self.r = from_browser_r
        self.buf = b""
        self.next_id = 0
        self.events = []

    def send(self, method, params=None, session=None, timeout=60):
        self.next_id += 1
        msg = {"id": self.next_id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self.w, json.dumps(msg).encode() + b"\0")
        deadline = time.time() + timeout
        while True:
            m = self.read(deadline)
            if m is None:
                raise RuntimeError(f"no answer to {method} within {timeout} s")
            if m.get("id") == self.next_id:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m.get("result", {})
            self.events.append(m)

    def read(self, deadline):
        while b"\0" not in self.buf:
            left = deadline - time.time()
            if left <= 0:
                return None
            ready, _, _ = select.select([self.r], [], [], left)
            if not ready:
                return None
            chunk = os.read(self.r, 1 << 20)
            if not chunk:
                raise RuntimeError("the browser closed the pipe: " + self.stderr_tail())
            self.buf += chunk
        raw, self.buf = self.buf.split(b"\0", 1)
        return json.loads(raw)

    def pump(self, seconds):
        deadline = time.time() + seconds
        while True:
            m = self.read(deadline)
            if m is None:
                return
            self.events.append(m)

    def wait_event(self, method, seconds):
        deadline = time.time() + seconds
        for e in self.events:
            if e.get("method") == method:
                return e
        while True:
            m = self.read(deadline)
            if m is None:
                raise RuntimeError(f"no {method} within {seconds} s")
            self.events.append(m)
            if m.get("method") == method:
                return m

    def stderr_tail(self):
        try:
            self.proc.kill()
            return self.proc.stderr.read().decode(errors="replace")[-2000:]
        except Exception:
            return ""

    def close(self):
        try:
            self.send("Browser.close", timeout=10)
        except Exception:
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self.w)
        os.close(self.r)


def png_facts(data):
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    width, height = struct.unpack(">II", data[16:24])
    idat = b""
    pos = 8
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        if kind == b"IDAT":
            idat += data[pos + 8 : pos + 8 + length]
        pos += 12 + length
    raw = zlib.decompress(idat)
    # Filtered scanlines of a blank image are (almost) all zero bytes; a page with text
    # and charts is not.
    nonzero = 1.0 - raw.count(0) / max(len(raw), 1)
    return {"bytes": len(data), "width": width, "height": height, "nonzero_fraction": nonzero}


def main():
    req = json.load(sys.stdin)
    exe = shutil.which(req.get("chromium", "chromium"))
    if exe is None:
        raise SystemExit("chromium is not installed (Debian: apt-get install -y chromium)")
    page = pathlib.Path(req["html"]).resolve()
    url = page.as_uri()
    width = int(req.get("width", 1400))
    with tempfile.TemporaryDirectory(prefix="disperse-chromium-") as profile:
        b = Browser(exe, profile)
        try:
            target = b.send("Target.createTarget", {"url": "about:blank"})["targetId"]
            s = b.send("Target.attachToTarget", {"targetId": target, "flatten": True})[
                "sessionId"
            ]
            for m in ["Runtime.enable", "Log.enable", "Page.enable", "Network.enable"]:
                b.send(m, session=s)
            b.send(
                "Emulation.setDeviceMetricsOverride",
                {"width": width, "height": 1000, "deviceScaleFactor": 1, "mobile": False},
                session=s,
            )
            b.events.clear()
            nav = b.send("Page.navigate", {"url": url}, session=s)
            if nav.get("errorText"):
                raise RuntimeError(f"navigation failed: {nav['errorText']}")
            b.wait_event("Page.loadEventFired", 60)
            b.pump(1.0)
            title = b.send(
                "Runtime.evaluate", {"expression": "document.title", "returnByValue": True}, session=s
            )["result"].get("value")
            metrics = b.send("Page.getLayoutMetrics", session=s)
            size = metrics.get("cssContentSize") or metrics["contentSize"]
            top, height = 0, min(int(size["height"]), MAX_SHOT_HEIGHT)
            if "clip" in req:  # [top, height]: one part of the page (to look at)
                top, height = req["clip"]
            shot = b.send(
                "Page.captureScreenshot",
                {
                    "format": "png",
                    "captureBeyondViewport": True,
                    "clip": {"x": 0, "y": top, "width": width, "height": height, "scale": 1},
                },
                session=s,
                timeout=120,
            )
            b.pump(0.2)
        finally:
            b.close()
    data = base64.b64decode(shot["data"])
    pathlib.Path(req["png"]).write_bytes(data)

    def mine(e):
        return e.get("sessionId") == s

    console_errors, exceptions, log_errors, requests = [], [], [], []
    for e in filter(mine, b.events):
        m, p = e.get("method"), e.get("params", {})
        if m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            console_errors.append(
                " ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", []))
            )
        elif m == "Runtime.exceptionThrown":
            d = p.get("exceptionDetails", {})
            exceptions.append(d.get("exception", {}).get("description") or d.get("text", ""))
        elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
            log_errors.append(p["entry"].get("text", "") + " " + p["entry"].get("url", ""))
        elif m == "Network.requestWillBeSent":
            u = p.get("request", {}).get("url", "")
            if u != url and not u.startswith("data:"):
                requests.append(u)
    json.dump(
        {
            "title": title,
            "console_errors": console_errors,
            "exceptions": exceptions,
            "log_errors": log_errors,
            "requests": requests,
            "content_height": size["height"],
            "png": png_facts(data),
        },
        sys.stdout,
    )


if __name__ == "__main__":
    main()
