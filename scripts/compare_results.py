"""Compare two `scenepolicy eval` results.json files on everything but timings: the accuracy,
recognition-rate, runs and decision figures of every method, home and price, and the tuning.

    python scripts/compare_results.py BEFORE/results.json AFTER/results.json

Prints how many values were compared and each difference; exits 1 when any figure differs.
Timings (mct, decode ms, wall seconds) and where the run read its files from are left out: they
depend on the machine and the command line, not on the code's behaviour."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

LEFT_OUT = ("mct", "decode", "wall", "timing", "_ms", "seconds", "command", "data", "source", "cache")


def differences(a, b, path: str = "") -> tuple[int, list[str]]:
    if isinstance(a, dict) and isinstance(b, dict):
        n, out = 0, []
        for k in sorted(set(a) | set(b)):
            if any(t in k for t in LEFT_OUT):
                continue
            if k not in a or k not in b:
                out.append(f"{path}/{k}: only in {'after' if k in b else 'before'}")
                continue
            m, d = differences(a[k], b[k], f"{path}/{k}")
            n, out = n + m, out + d
        return n, out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return 1, [f"{path}: {len(a)} items before, {len(b)} after"]
        n, out = 0, []
        for i, (x, y) in enumerate(zip(a, b)):
            m, d = differences(x, y, f"{path}[{i}]")
            n, out = n + m, out + d
        return n, out
    return 1, ([] if a == b else [f"{path}: {a!r} before, {b!r} after"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    args = ap.parse_args()
    try:
        a, b = (json.loads(p.read_text()) for p in (args.before, args.after))
    except (OSError, json.JSONDecodeError) as e:
        print(f"compare_results: {e}", file=sys.stderr)
        return 2
    n, diffs = differences(a, b)
    print(f"{n} values compared, {len(diffs)} differ")
    for d in diffs:
        print("  " + d)
    return 1 if diffs else 0


if __name__ == "__main__":
    raise SystemExit(main())
