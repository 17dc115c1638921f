"""Which PyPI projects could ship image-model weights? Lists every project whose name mentions a
vision architecture or pretrained weights and whose largest release file is big enough to hold a
backbone, with its summary, so that a person can read the short list (issue 3: is there a
scene-pretrained or stronger ImageNet backbone that a pip package ships?).

Needs internet access to pypi.org (the development machine has it; CI does not run this).
Usage: python scripts/scan_pypi_weights.py [--min-mb 8] | tee logs/pypi_scan.txt"""

import argparse
import concurrent.futures as cf
import json
import re
import urllib.request

INDEX = "https://pypi.org/simple/"
KEYWORDS = (
    "places", "clip", "resnet", "efficientnet", "convnext", "mobilenet", "vit", "dino", "scene", "imagenet", "regnet",
    "swin", "densenet", "inception", "vgg", "squeezenet", "shufflenet", "ghostnet", "mnasnet", "pretrained", "weights",
    "timm", "torchvision", "backbone", "siglip", "eva02", "beit", "deit",
)

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--min-mb", type=float, default=8.0, help="smallest release file worth reading about (default 8 MB)")
ap.add_argument("--threads", type=int, default=32)
args = ap.parse_args()


def all_names() -> list[str]:
    with urllib.request.urlopen(INDEX, timeout=300) as r:
        html = r.read().decode()
    return re.findall(r'<a href="[^"]*">([^<]+)</a>', html)


def largest_file(name: str) -> tuple[str, int, str]:
    try:
        with urllib.request.urlopen(f"https://pypi.org/pypi/{name}/json", timeout=30) as r:
            d = json.load(r)
        return name, max((u["size"] for u in d["urls"]), default=0), (d["info"]["summary"] or "").strip()
    except Exception as e:  # a project with no release, or a transient error: reported, not fatal
        return name, -1, f"(not read: {type(e).__name__})"


names = all_names()
pattern = re.compile("|".join(KEYWORDS), re.IGNORECASE)
cands = [n for n in names if pattern.search(n)]
print(f"{len(names)} PyPI projects; {len(cands)} with a name matching {', '.join(KEYWORDS)}", flush=True)
with cf.ThreadPoolExecutor(args.threads) as ex:
    rows = list(ex.map(largest_file, cands))
unread = [n for n, s, _ in rows if s < 0]
big = sorted((r for r in rows if r[1] >= args.min_mb * 1e6), key=lambda r: -r[1])
print(f"{len(big)} whose largest release file is at least {args.min_mb:g} MB ({len(unread)} could not be read):")
for n, s, summary in big:
    print(f"{s / 1e6:8.1f} MB  {n}: {summary[:110]}")
