"""Take the README's screenshot with the browser-test tooling (Chromium + Playwright).

    python -m tests.browser.screenshot [docs/app.png]
    python -m tests.browser.screenshot docs/replay.png --replay=static/replays/crossing.json --step=20

The app runs in-process with visual meshes; the crossing scene's ball is placed beside the
planned path so the strip is bent around it (or, with ``--replay``, the result file's step
``--step`` is shown), then the page is captured once it has settled.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from estrip_app.server import AppConfig, EstripApp

from .test_browser import CHROMIUM, FLAGS


def main(out: str = "docs/app.png", replay: str | None = None, step: int = 20) -> None:
    from playwright.sync_api import sync_playwright

    app = EstripApp(AppConfig(port=0, animate=False, light_geometry="--light" in sys.argv, replay=replay)).start()
    app.wait_ready(30)
    if app.feed is not None and app.feed.replay is not None:
        app.feed.replay.inbox.seek(step)
    else:
        app.inbox.move_obstacle("ball", (1.5, 0.3, 0.75), (1.0, 0.0, 0.0, 0.0))
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(app.url)
        time.sleep(25)  # software WebGL with visual meshes draws slowly
        close = page.locator("button.mantine-Notification-closeButton")
        for k in range(close.count()):
            close.nth(k).click()
        time.sleep(3)
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=out)
        browser.close()
    app.stop()
    print(f"wrote {out}")


if __name__ == "__main__":
    options = dict(a[2:].split("=", 1) for a in sys.argv[1:] if a.startswith("--") and "=" in a)
    main(
        *[a for a in sys.argv[1:] if not a.startswith("--")],
        replay=options.get("replay"),
        step=int(options.get("step", 20)),
    )
