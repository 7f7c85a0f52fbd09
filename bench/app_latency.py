"""Measure the live app: loop rate with a client connected, display rate, drag-to-strip latency.

    python bench/app_latency.py [--drags 20] [--browser]

Starts the app in-process (light geometry, scripted motion paused), connects one headless
websocket client (or, with ``--browser``, headless Chromium as well), and drags the crossing
scene's ball onto the path and back ``--drags`` times. The latency of one drag is the time from
sending the pose to receiving the first strip-lines frame that shows the strip bent by > 1 cm.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from estrip_app.server import AppConfig, EstripApp  # noqa: E402
from tests.app.viser_ws import ViserClient  # noqa: E402

ON_PATH, AWAY = (1.5, 0.35, 0.8), (1.5, 1.5, 0.8)


def lowest_y(c: ViserClient) -> float:
    return float(np.asarray(c.node("/strip/lines")["props"]["points"]).reshape(-1, 2, 3)[:, :, 1].min())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--drags", type=int, default=20)
    ap.add_argument("--browser", action="store_true", help="also render the page in headless Chromium")
    args = ap.parse_args()
    app = EstripApp(AppConfig(port=0, light_geometry=True, animate=False)).start()
    app.wait_ready()
    browser = None
    if args.browser:
        from playwright.sync_api import sync_playwright

        pw = sync_playwright().start()
        browser = pw.chromium.launch(
            executable_path="/usr/bin/chromium", headless=True, args=["--no-sandbox", "--disable-gpu"]
        )
        page = browser.new_page(viewport={"width": 960, "height": 640})
        page.goto(app.url)
    with ViserClient(app.url) as c:
        c.wait_for(lambda c: c.node("/strip/lines"), 10)
        time.sleep(3.0)
        seq0, f0, t0 = app.loop.latest.seq, app.publisher.frames, time.monotonic()
        time.sleep(5.0)
        dt = time.monotonic() - t0
        loop_hz = (app.loop.latest.seq - seq0) / dt
        display_hz = (app.publisher.frames - f0) / dt
        latencies = []
        for _ in range(args.drags):
            c.drag("/obstacles/ball", AWAY)
            time.sleep(1.5)  # the strip relaxes back to the plan
            base = lowest_y(c)
            sent = time.monotonic()
            c.drag("/obstacles/ball", ON_PATH)
            arrived = c.wait_for(
                lambda c, sent=sent, base=base: (
                    c.nodes["/strip/lines"]["updated"] > sent
                    and lowest_y(c) < base - 0.01
                    and c.nodes["/strip/lines"]["updated"]
                ),
                timeout=5,
            )
            latencies.append((arrived - sent) * 1e3)
            time.sleep(0.5)
        ms = np.array(latencies)
    print(f"client(s): 1 websocket{' + headless Chromium' if browser else ''}")
    print(f"loop rate      {loop_hz:8.0f} Hz (strip updates per second, every update certified)")
    print(f"display rate   {display_hz:8.1f} Hz (frames published)")
    print(
        f"drag-to-strip  median {np.median(ms):.0f} ms, p95 {np.percentile(ms, 95):.0f} ms, "
        f"max {ms.max():.0f} ms over {len(ms)} drags"
    )
    if browser is not None:
        browser.close()
        pw.stop()
    app.stop()


if __name__ == "__main__":
    main()
