"""`make demo`: the main job on the shipped model, end to end on this machine.

1. Render one simulated home with a seed no test or training split uses, with photo panels from
   places5/val like the default validation and test homes (``scenepolicy.data.places``: without
   the photos it stops and names ``make places5``; ``--photos ''`` renders a home without them).
2. Start the service on models/default (a real uvicorn process on a free loopback port, through
   scenepolicy.clients.local_server like the tests).
3. Replay paths through it with two robots in parallel, through the client SDK, and print
   accuracy, recognition rate, decisions and latency per stage. The fleet page's address is printed
   first: open it to see the two maps build (``GET /ui``).
4. Keep serving for ``DEMO_HOLD_S`` seconds (default 10) with the robots' maps, or until Ctrl-C with
   ``DEMO_HOLD=1``.
5. Save a contact sheet of one scan point and the home's path statistics beside the output.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from scenepolicy.clients.local_server import ServerProcess
from scenepolicy.data.places import require_places
from scenepolicy.errors import UserError

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
DEMO_SEED = 90417  # not used by the default split or by any test


def sh(*args: str) -> None:
    print("$", " ".join(args), flush=True)
    subprocess.run(args, check=True)


def hold(url: str) -> None:
    """Keep the server up so the page can still be looked at: DEMO_HOLD=1 until Ctrl-C, else DEMO_HOLD_S seconds."""
    forever = os.environ.get("DEMO_HOLD", "").lower() in ("1", "true", "yes")
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # `kill` ends the hold like Ctrl-C: the server stops too
    seconds = float(os.environ.get("DEMO_HOLD_S", "10"))
    print(f"demo: serving the fleet page {url}/ui " + ("until Ctrl-C" if forever else f"for {seconds:g} s more "
          "(DEMO_HOLD=1: until Ctrl-C)"), flush=True)
    try:
        if forever:
            while True:
                time.sleep(3600)
        time.sleep(seconds)
    except KeyboardInterrupt:
        pass


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="runs/demo", help="folder for the demo home and pictures")
    ap.add_argument("--bundle", default="models/default")
    ap.add_argument("--paths", type=int, default=30, help="paths to replay")
    ap.add_argument("--robots", type=int, default=2)
    ap.add_argument("--photos", default=None,
                    help="photos for the demo home's panels (one folder per scene type; default: places5/val, "
                         "`make places5`); '' for a home without photo panels (lower accuracy than the default homes)")
    args = ap.parse_args()

    bundle = ROOT / args.bundle
    if not (bundle / "manifest.json").is_file():
        print(f"demo: no model bundle at {bundle}: run `make models` first (it trains and exports one)", file=sys.stderr)
        return 2
    out = ROOT / args.out
    homes = out / "homes"
    scenepolicy = str(BIN / "scenepolicy")
    if not any(homes.glob("Home_*")):
        panels: list[str] = []
        if args.photos != "":  # every wall face, as in the default split
            try:
                photos = Path(args.photos) if args.photos else require_places("val")
            except UserError as e:
                print(f"demo: {e}; or --photos '' for a home without photo panels", file=sys.stderr)
                return 2
            if not photos.is_dir():
                print(f"demo: --photos {photos}: no such folder (one sub-folder per scene type)", file=sys.stderr)
                return 2
            panels = ["--photos", str(photos), "--photo-panels", "1"]
        sh(scenepolicy, "sim", "generate", "--homes", "1", "--seed", str(DEMO_SEED), "--first-scene", "901", "--out", str(homes), *panels)
    home = sorted(homes.glob("Home_*"))[0]
    sh(scenepolicy, "sim", "contact-sheet", str(home), "--point", "0", "--out", str(out / "contact_sheet.png"))
    sh(scenepolicy, "sim", "paths", "--data", str(homes), "--paths", str(args.paths), "--out", str(out / "paths.png"))

    server = ServerProcess(bundle, env={"SCENEPOLICY_LOG_LEVEL": "warning"}, args=("--threads", "1"), omp_threads=None,
                           ready_timeout=120)
    try:
        server.start()
    except RuntimeError as e:
        print(f"demo: {e}", file=sys.stderr)
        return 1
    try:
        print(f"demo: the fleet page, live while the robots walk: {server.url}/ui", flush=True)
        sh(scenepolicy, "replay", "--server", server.url, "--data", str(homes), "--paths", str(args.paths),
           "--robots", str(args.robots), "--keep-sessions")
        hold(server.url)
    finally:
        server.stop()
    print(f"demo: pictures in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
