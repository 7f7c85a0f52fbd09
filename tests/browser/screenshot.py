"""Take the README's screenshot with the browser-test tooling (Chromium + Playwright).

    python -m tests.browser.screenshot [docs/app.png]

The app runs in-process with visual meshes; the crossing scene's ball is placed beside the
planned path so the strip is bent around it, then the page is captured once it has settled.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from estrip_app.server import AppConfig, EstripApp

from .test_browser import CHROMIUM, FLAGS


def main(out: str = "docs/app.png") -> None:
    from playwright.sync_api import sync_playwright

    app = EstripApp(AppConfig(port=0, animate=False, light_geometry="--light" in sys.argv)).start()
    app.wait_ready(30)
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
    main(*[a for a in sys.argv[1:] if a != "--light"])
