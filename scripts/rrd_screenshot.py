"""Renders a Rerun recording with its blueprint to a PNG, headless (to see what a user sees).

Usage: python scripts/rrd_screenshot.py RUN.rrd OUT.png [--wait 8] [--port 9931]

Needs a Vulkan driver (``apt-get install -y mesa-vulkan-drivers`` for the software one).
Unlike ``rerun --headless --screenshot-to``, which shoots on its first frames (long runs'
plots are still empty then), this waits ``--wait`` seconds for the viewer to load.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from rerun.experimental import ViewerClient


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd", type=Path)
    ap.add_argument("png", type=Path)
    ap.add_argument("--wait", type=float, default=8.0, help="seconds to let the viewer load, default 8")
    ap.add_argument("--port", type=int, default=9931, help="gRPC port of the spawned viewer, default 9931")
    a = ap.parse_args()
    viewer = ViewerClient.spawn(headless=True, port=a.port, hide_welcome_screen=True)
    try:
        time.sleep(2.0)  # let the spawned viewer start listening
        viewer.open(str(a.rrd.resolve()))
        time.sleep(a.wait)
        viewer.save_screenshot(str(a.png.resolve()))
    finally:
        viewer.quit()
    print(a.png)


if __name__ == "__main__":
    main()
