"""Drive Debian's chromium headless with software WebGL (SwiftShader) from the tests.

`Browser.capture` loads a page once with Chromium's own ``--screenshot`` and ``--dump-dom``
under a virtual time budget (the budget only runs out once the page is idle, so the picture is
the one drawn after loading); `Browser.first_report` opens it in real time and waits for the
page's own report (``__report``, see `render.viewer.serve`).
"""
from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
FLAGS = ["--headless=new", "--enable-unsafe-swiftshader", "--no-sandbox", "--use-gl=angle",
         "--use-angle=swiftshader", "--disable-background-networking", "--disable-component-update",
         "--disable-sync", "--no-first-run", "--hide-scrollbars", "--mute-audio",
         "--force-device-scale-factor=1"]


class Browser:
    """A viewer folder served on 127.0.0.1 and opened in fresh chromium processes."""

    def __init__(self, folder: Path):
        from render.viewer import serve

        self.reports: list[dict] = []
        self._got = threading.Event()

        def on_report(fields):
            self.reports.append(fields)
            self._got.set()

        self.server, self.url = serve(folder, on_report=on_report)
        self._thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()

    def _command(self, profile: str, size, extra) -> list[str]:
        return [CHROMIUM, *FLAGS, f"--user-data-dir={profile}", f"--window-size={size[0]},{size[1]}", *extra]

    def capture(self, query: str, *, size=(320, 240), budget_ms: int = 20000, timeout: float = 90.0,
                dom: bool = False):
        """(image (h, w, 3) uint8, status dict) of ``index.html?QUERY``; with `dom`, also the
        page's DOM as chromium's ``--dump-dom`` writes it (str)."""
        from render.images import read_image, to_uint8

        with tempfile.TemporaryDirectory(prefix="mhvcsp-chromium-",
                                         ignore_cleanup_errors=True) as tmp:
            shot = Path(tmp) / "shot.png"
            cmd = self._command(str(Path(tmp) / "profile"), size,
                                [f"--virtual-time-budget={budget_ms}", f"--screenshot={shot}", "--dump-dom",
                                 f"{self.url}?{query}"])
            out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
            if not shot.is_file():
                raise AssertionError(f"chromium wrote no screenshot of ?{query}: {out.stderr[-2000:]}")
            img, _ = read_image(shot)
        shown = to_uint8(img[..., :3])
        return (shown, status_of(out.stdout), out.stdout) if dom else (shown, status_of(out.stdout))

    def first_report(self, query: str, *, size=(640, 480), timeout: float = 60.0) -> dict:
        """The page's first report (state, ms to the first frame drawn, errors), in real time."""
        self._got.clear()
        self.reports.clear()
        # chromium's helper processes may still write into the profile after the browser
        # process exits: stop the whole process group, and do not fail on what they leave
        with tempfile.TemporaryDirectory(prefix="mhvcsp-chromium-",
                                         ignore_cleanup_errors=True) as tmp:
            cmd = self._command(str(Path(tmp) / "profile"), size, [f"{self.url}?{query}"])
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                    start_new_session=True)
            try:
                t0 = time.perf_counter()
                ok = self._got.wait(timeout)
                wall = time.perf_counter() - t0
            finally:
                _stop_group(proc)
        if not ok:
            raise AssertionError(f"the page ?{query} sent no report within {timeout} s")
        return {**self.reports[0], "wall_s": wall}


def _stop_group(proc: subprocess.Popen) -> None:
    """Terminate chromium and every process of its group, killing what is left after 10 s."""
    for sig, wait in ((signal.SIGTERM, 10), (signal.SIGKILL, 10)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(wait)
            break
        except subprocess.TimeoutExpired:
            continue
    try:    # the group's helpers, after the browser process itself has gone
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def element(dom: str, ident: str) -> tuple[dict, str]:
    """(attributes, inner HTML) of the element with id `ident` (its first attribute) in a
    ``--dump-dom`` dump, the attribute values unescaped; the inner HTML ends at the first closing
    tag of its kind (so it is whole only for an element holding none of its own tag)."""
    import html

    m = re.search(rf'<(\w+) id="{re.escape(ident)}"([^>]*)>(.*?)</\1>', dom, re.DOTALL)
    if not m:
        raise AssertionError(f"the page has no element #{ident}")
    attrs = {k: html.unescape(v) for k, v in re.findall(r'([\w-]+)="([^"]*)"', m.group(2))}
    return attrs, m.group(3)


def text_of(fragment: str) -> str:
    """The text of an HTML fragment (tags dropped, entities unescaped)."""
    import html

    return html.unescape(re.sub(r"<[^>]+>", "", fragment))


def status_of(dom: str) -> dict:
    """``{"state", "text", "ms", "loaded"}`` of the page's ``#status`` element in a ``--dump-dom`` dump."""
    m = re.search(r'<div id="status"([^>]*)>([^<]*)<', dom)
    if not m:
        return {"state": "missing", "text": dom[-500:], "ms": None, "loaded": None}
    attrs = dict(re.findall(r'([\w-]+)="([^"]*)"', m.group(1)))
    return {"state": attrs.get("data-state"), "text": m.group(2), "ms": attrs.get("data-first-frame-ms"),
            "loaded": attrs.get("data-loaded")}
