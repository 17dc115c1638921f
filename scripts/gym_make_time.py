"""How long `gym.make` takes with no arguments, as a user meets it: each call in a new interpreter
that imports gymnasium alone; call 1 renders the home and runs the shipped models on its views
when the cache lacks them, the later calls read the cache back.

    python scripts/gym_make_time.py                    # the checkout's runs/cache/ (warm after one call)
    python scripts/gym_make_time.py --cache /tmp/c     # an empty cache: a fresh clone's first call

Prints one line per call and exits 1 when a call after the first takes more than 5 s.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

IDS = ("scenepolicy/LookAround-v0", "scenepolicy/NodeLabelling-v0")
LATER_LIMIT_S = 5.0
CALL = """
import json, time
t0 = time.perf_counter()
import gymnasium as gym
imported = time.perf_counter()
try:
    env = gym.make("scenepolicy.training:{env_id}")
except Exception as e:
    from scenepolicy.errors import UserError
    if not isinstance(e, UserError):
        raise
    raise SystemExit(str(e))  # one line, e.g. the photos are missing
made = time.perf_counter()
env.reset(seed=0)
env.step(2)
print(json.dumps({{"import_s": imported - t0, "make_s": made - imported}}))
"""


def time_call(env_id: str, env: dict) -> tuple[dict, str]:
    run = subprocess.run([sys.executable, "-c", CALL.format(env_id=env_id)], capture_output=True, text=True, env=env)
    if run.returncode != 0:
        sys.exit(run.stderr.strip().splitlines()[-1] if run.stderr.strip() else f"{env_id}: exit {run.returncode}")
    return json.loads(run.stdout.strip().splitlines()[-1]), run.stderr


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cache", help="cache folder (SCENEPOLICY_CACHE) instead of the checkout's runs/cache/")
    p.add_argument("--later", type=int, default=2, help="later calls per id, timed after the first")
    args = p.parse_args(argv)
    env = dict(os.environ, **({"SCENEPOLICY_CACHE": args.cache} if args.cache else {}))
    slow = []
    for env_id in IDS:
        for i in range(1 + args.later):
            t, stderr = time_call(env_id, env)
            rendered = " (rendered the home first)" if "generating" in stderr else ""
            print(f"{env_id} call {i + 1}: gym.make {t['make_s']:.2f} s (import gymnasium {t['import_s']:.2f} s){rendered}",
                  flush=True)
            if i and t["make_s"] > LATER_LIMIT_S:
                slow.append(f"{env_id}: {t['make_s']:.2f} s")
    if slow:
        print(f"later calls over {LATER_LIMIT_S:g} s: {'; '.join(slow)}")
    return 1 if slow else 0


if __name__ == "__main__":
    sys.exit(main())
