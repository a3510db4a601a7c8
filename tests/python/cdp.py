"""A small Chrome DevTools Protocol client for the browser tests: Debian's headless Chromium with
--remote-debugging-port, driven over its WebSocket (Page.navigate, Runtime.evaluate,
Page.captureScreenshot, Input.dispatchKeyEvent). `chromium --headless --screenshot` never fires
on a page that holds a live stream (it never finishes loading); the protocol does."""

import base64
import json
import os
import shutil
import socket
import subprocess
import time
import urllib.request

import websocket


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def chromium_path():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


class Browser:
    """A headless Chromium with its own profile in `profile_dir`; `close()` ends it."""

    def __init__(self, profile_dir):
        exe = chromium_path()
        if exe is None:
            raise RuntimeError("no chromium on PATH (scripts/deps installs Debian's chromium)")
        os.makedirs(profile_dir, exist_ok=True)
        self.port = free_port()
        self.log = open(os.path.join(profile_dir, "chromium.log"), "w")
        args = [exe, "--headless=new", "--disable-gpu", "--no-first-run", "--no-default-browser-check",
                "--disable-extensions", "--disable-background-networking", "--mute-audio",
                f"--remote-debugging-port={self.port}", f"--user-data-dir={profile_dir}",
                "--window-size=1280,900", "about:blank"]
        if os.geteuid() == 0:
            args.insert(1, "--no-sandbox")  # CI runs as root; Chromium refuses the sandbox there
        self.proc = subprocess.Popen(args, stdout=self.log, stderr=subprocess.STDOUT)
        deadline = time.time() + 30
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/json/version", timeout=1) as r:
                    json.load(r)
                break
            except OSError:
                if self.proc.poll() is not None or time.time() > deadline:
                    raise RuntimeError("chromium did not start: " + open(self.log.name).read()[-2000:])
                time.sleep(0.2)

    def new_tab(self, url="about:blank"):
        req = urllib.request.Request(f"http://127.0.0.1:{self.port}/json/new?{url}", method="PUT")
        with urllib.request.urlopen(req, timeout=10) as r:
            info = json.load(r)
        return Tab(info["webSocketDebuggerUrl"])

    def close(self):
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.log.close()


class Tab:
    def __init__(self, ws_url):
        # No Origin header: Chromium accepts DevTools connections without one.
        self.ws = websocket.create_connection(ws_url, timeout=30, suppress_origin=True)
        self.next_id = 0

    def call(self, method, **params):
        self.next_id += 1
        mid = self.next_id
        self.ws.send(json.dumps({"id": mid, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == mid:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def navigate(self, url):
        self.call("Page.enable")
        self.call("Page.navigate", url=url)

    def eval(self, expression):
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expression}: {r['exceptionDetails']}")
        return r["result"].get("value")

    def wait_for(self, expression, timeout=30, what=None):
        """Evaluates `expression` until it is truthy; returns its value."""
        deadline = time.time() + timeout
        while True:
            v = self.eval(expression)
            if v:
                return v
            if time.time() > deadline:
                raise AssertionError(f"timed out after {timeout} s waiting for {what or expression}")
            time.sleep(0.1)

    def key(self, key):
        for kind in ("keyDown", "keyUp"):
            self.call("Input.dispatchKeyEvent", type=kind, key=key, text=key if kind == "keyDown" else "")

    def screenshot(self, path):
        data = self.call("Page.captureScreenshot", format="png")["data"]
        with open(path, "wb") as f:
            f.write(base64.b64decode(data))

    def close(self):
        """Closes the page itself (a tab left open would go on pulling frames), then the socket."""
        try:
            self.call("Page.close")
        except (RuntimeError, OSError, websocket.WebSocketException):
            pass
        self.ws.close()
