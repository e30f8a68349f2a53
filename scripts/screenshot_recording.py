"""A PNG of a rerun recording in the real viewer, headless (how the README's picture is made).

Usage:
    python scripts/screenshot_recording.py IN.rrd OUT.png [--timeline occluded-1003]
                                           [--at-s 12.5] [--size 1600x1000]

Starts the rerun viewer binary with ``--headless`` on a free port, waits until it
has loaded the recording, moves the time cursor (the end of the timeline, or
``--at-s`` seconds into it), and saves the viewer's own screenshot once two in a
row are identical (chunks are fetched lazily). Without a GPU it needs a software
Vulkan driver: ``apt-get install mesa-vulkan-drivers`` (lavapipe); Mesa's GL path
does not work with the viewer here. About 3 s on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time
from pathlib import Path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _viewer_binary() -> str:
    import rerun_cli  # the real binary; the venv's `rerun` script is a wrapper around it

    return str(Path(rerun_cli.__file__).parent / "rerun")


def screenshot(rrd: Path, out: Path, *, timeline: str | None = None, at_s: float | None = None,
               size: str = "1600x1000", timeout_s: float = 120.0) -> None:
    from rerun.experimental import ViewerClient

    port = _free_port()
    env = dict(os.environ, RUST_LOG="error", RERUN_ANALYTICS="0")
    viewer = subprocess.Popen(
        [_viewer_binary(), "--headless", "--port", str(port), "--window-size", size,
         "--hide-welcome-screen", str(rrd.resolve())],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + timeout_s

    def wait(what: str) -> None:
        if viewer.poll() is not None:
            sys.exit(f"the viewer exited ({viewer.returncode}) while {what}")
        if time.monotonic() > deadline:
            sys.exit(f"timed out after {timeout_s:.0f} s {what}")
        time.sleep(0.2)

    try:
        client = None
        while client is None:
            try:
                client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
                client.get_state()
            except Exception:  # not listening yet
                client = None
                wait("starting")
        while True:
            state = client.get_state()
            if state.recordings and all(r.timelines for r in state.recordings) \
                    and not state.loading:
                break
            wait("loading the recording")
        if at_s is None:
            client.set_time(timeline, play_state="following")
        else:
            client.set_time(timeline, duration=at_s, play_state="paused")
        previous = None
        while True:
            png = client.take_screenshot()
            if png == previous:
                break
            if time.monotonic() > deadline:
                print("warning: the picture never settled; keeping the last one",
                      file=sys.stderr)
                break
            previous = png
            time.sleep(0.5)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(png)
        print(f"wrote {out} ({len(png) / 1e3:.0f} kB)")
    finally:
        viewer.terminate()
        try:
            viewer.wait(10)
        except subprocess.TimeoutExpired:
            viewer.kill()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--timeline", default=None, help="episode timeline, e.g. occluded-1003")
    ap.add_argument("--at-s", type=float, default=None,
                    help="seconds into the timeline (default: its end)")
    ap.add_argument("--size", default="1600x1000")
    a = ap.parse_args()
    screenshot(a.rrd, a.out, timeline=a.timeline, at_s=a.at_s, size=a.size)


if __name__ == "__main__":
    main()
