"""A screenshot of a running service's fleet page (``GET /ui``) in headless Chromium: Debian's
``chromium`` driven by Playwright (the dev extra), with a robot's map picked and one of its turned
nodes hovered. The README's picture (docs/fleet_page.png) is made this way while ``DEMO_HOLD=1 make
demo`` serves:

    python scripts/fleet_screenshot.py http://127.0.0.1:PORT --robot replay-0 --out docs/fleet_page.png
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("url", help="the service, e.g. http://127.0.0.1:8000")
    ap.add_argument("--robot", default="replay-0", help="the robot whose map is shown")
    ap.add_argument("--key", default=None, help="an API key, when the server has keys")
    ap.add_argument("--out", default="runs/ui/fleet_page.png")
    ap.add_argument("--width", type=int, default=1400)
    ap.add_argument("--height", type=int, default=960)
    ap.add_argument("--chromium", default=shutil.which("chromium") or "/usr/bin/chromium")
    args = ap.parse_args()
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        print("fleet_screenshot: playwright is not installed (pip install -e '.[dev]')", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=args.chromium, args=CHROMIUM_FLAGS)
        try:
            page = browser.new_page(viewport={"width": args.width, "height": args.height})
            page.goto(args.url.rstrip("/") + "/ui" + (f"?key={args.key}" if args.key else ""))
            row = f'#robots tr[data-robot="{args.robot}"]'
            page.wait_for_selector(row, timeout=60_000)
            page.click(row)
            page.wait_for_function("() => +document.getElementById('map').dataset.nodes > 0", timeout=60_000)
            page.wait_for_timeout(2500)
            turned = page.query_selector("#map line.turn")
            if turned is not None:
                page.hover(f'#map circle.node[data-node="{turned.get_attribute("data-node")}"]', force=True)
            page.screenshot(path=str(out))
        finally:
            browser.close()
    print(f"fleet_screenshot: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
