"""`scenepolicy sim generate | contact-sheet | paths`: simulated homes in AVD layout."""

from __future__ import annotations

import argparse

import time
from pathlib import Path

from scenepolicy.sim import paths_cli
from scenepolicy.data.places import HOW_TO_GET, places_root, require_places
from scenepolicy.errors import UserError


def _rooms(text: str) -> tuple[int, int]:
    try:
        parts = [int(v) for v in text.split("-")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--rooms {text!r}: use N or MIN-MAX, e.g. 3-8") from None
    lo, hi = (parts[0], parts[0]) if len(parts) == 1 else (parts[0], parts[1])
    if len(parts) > 2 or not 2 <= lo <= hi <= 12:
        raise argparse.ArgumentTypeError(f"--rooms {text!r}: use N or MIN-MAX with 2 <= MIN <= MAX <= 12")
    return lo, hi


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    g = sub.add_parser("generate", help="write procedural homes in AVD layout")
    g.add_argument("--out", required=True, type=Path, help="output folder (one Home_XXX_1 per home)")
    g.add_argument("--homes", type=int, default=None, help="number of homes (not with --split)")
    g.add_argument("--seed", type=int, default=0, help="seed; home i is drawn from (seed, i)")
    g.add_argument("--split", choices=["default"], help="write the default train (5) / val (2) / test (5) split (fixed seeds: --seed, --homes and --first-scene do not apply)")
    g.add_argument("--photos", type=Path, help="photo folder with one sub-folder per scene type (e.g. places5/train); "
                   "with --split, a folder holding train/ and val/ such trees (default: the places5 folder, "
                   "`make places5`): training homes take photos from train/, validation and test homes from val/")
    g.add_argument("--photo-panels", default=None,
                   help="fraction 0-1 of wall faces showing a photo, or MIN-MAX to draw one per home "
                        "(default 0; with --split 1: every wall face of 1 m or more, and --split with 0 needs no photos)")
    g.add_argument("--size", type=int, default=224, help="image width and height in pixels (default 224)")
    g.add_argument("--workers", type=int, default=2, help="render processes (default 2)")
    g.add_argument("--first-scene", type=int, default=1, help="scene number of the first home (Home_XXX_1)")
    g.add_argument("--spacing", type=float, default=0.4, help="scan grid spacing in metres (default 0.4)")
    g.add_argument("--rooms", type=_rooms, default=(3, 8), help="rooms per home: N or MIN-MAX (default 3-8)")
    g.add_argument("--points", type=_rooms_points, default=None, help="wanted scan points per home MIN-MAX at 0.4 m spacing (default 150-300)")
    g.add_argument("--label-map", default=None, metavar="TYPE=LABEL,...|FILE.json",
                   help="room types to build and the label each carries, e.g. bathroom=bathroom,kitchen=kitchen,office=work "
                        "(types may share a label; a type left out is not built; a type other than the five scene types gets "
                        "generic furniture); photos then come from --photos DIR/<label>/. Default: the five scene types")

    c = sub.add_parser("contact-sheet", help="picture of one scan point's 12 views, or a showcase")
    c.add_argument("home", type=Path, nargs="+", help="a generated home folder (Home_XXX_1); --showcase takes several")
    c.add_argument("--point", type=int, default=0, help="scan point index (default 0)")
    c.add_argument("--showcase", action="store_true", help="views of every room type, a near-wall and a doorway view")
    c.add_argument("--tile", type=int, default=160, help="tile size in pixels (default 160)")
    c.add_argument("--out", required=True, type=Path, help="PNG to write")

    h = sub.add_parser("photo-pool", help="link the photos a classifier held out into a folder (panels for policy homes)")
    h.add_argument("--photos", required=True, type=Path, help="the classifier's training photos (one sub-folder per scene type)")
    h.add_argument("--holdout", type=float, default=0.1, help="held-out fraction of each class (default 0.1, the classifier's)")
    h.add_argument("--seed", type=int, default=0, help="seed of the hold-out split (default 0, the classifier's)")
    h.add_argument("--out", required=True, type=Path, help="folder to write (links only)")

    p = sub.add_parser("paths", help="path statistics of homes (scenepolicy.data.paths)", add_help=True)
    paths_cli.paths_add_arguments(p)


def _fraction_or_range(text: str) -> float | tuple[float, float]:
    try:
        parts = [float(v) for v in text.split("-")]
    except ValueError:
        raise UserError(f"--photo-panels {text!r}: use a fraction such as 0.6, or MIN-MAX such as 0.2-1.0") from None
    if len(parts) > 2 or not all(0.0 <= v <= 1.0 for v in parts) or (len(parts) == 2 and parts[0] > parts[1]):
        raise UserError(f"--photo-panels {text!r}: must be a fraction between 0 and 1, or MIN-MAX with MIN <= MAX")
    return parts[0] if len(parts) == 1 else (parts[0], parts[1])


def _rooms_points(text: str) -> tuple[int, int]:
    try:
        lo, hi = (int(v) for v in text.split("-"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--points {text!r}: use MIN-MAX, e.g. 150-300") from None
    if not 1 <= lo <= hi:
        raise argparse.ArgumentTypeError(f"--points {text!r}: need 1 <= MIN <= MAX")
    return lo, hi


def _check_photo_tree(folder: Path, labels: tuple[str, ...]) -> None:
    from scenepolicy.sim.home import list_photos

    found = list_photos(folder, labels)
    empty = [k for k, v in found.items() if not v]
    if empty:
        raise UserError(f"--photos {folder}: no photos (jpg/png) in sub-folder(s) {', '.join(empty)}; "
                        f"it needs one sub-folder per label: {', '.join(labels)}")


def _gen_config(args: argparse.Namespace):
    from scenepolicy.sim.generate import DEFAULT_SPLIT_PHOTO_PANELS, GenConfig, split_photo_dirs
    from scenepolicy.sim.home import HomeConfig
    from scenepolicy.sim.render import Camera

    if args.split and args.photos is None and args.photo_panels is None:  # the default split's homes carry photos
        args.photos = require_places()
    if args.photo_panels is None:
        args.photo_panels = DEFAULT_SPLIT_PHOTO_PANELS if args.split and args.photos is not None else 0.0
    elif isinstance(args.photo_panels, str):
        args.photo_panels = _fraction_or_range(args.photo_panels)
    density_range = args.photo_panels if isinstance(args.photo_panels, tuple) else None
    density = density_range[1] if density_range else args.photo_panels
    from scenepolicy.sim.label_map import DEFAULT_MAP, parse_label_map

    label_map = DEFAULT_MAP if getattr(args, "label_map", None) is None else parse_label_map(args.label_map)
    if args.split and not label_map.is_default:
        raise UserError("--split default builds the five scene types: leave out --label-map, or use --homes N")
    if args.photos is not None:
        if not args.photos.is_dir():
            raise UserError(f"--photos {args.photos}: folder not found (give a folder with one sub-folder per scene type; "
                            f"with --split, one holding train/ and val/ such folders); no places5 photos yet: {HOW_TO_GET}")
        for folder in (sorted(set(split_photo_dirs(args.photos).values())) if args.split else [args.photos]):
            _check_photo_tree(folder, label_map.labels)
    elif density > 0:
        raise UserError("--photo-panels needs --photos DIR (a folder with one sub-folder of photos per scene type)")
    if not 32 <= args.size <= 1024:
        raise UserError(f"--size {args.size}: use 32 to 1024 pixels")
    if args.workers < 1:
        raise UserError(f"--workers {args.workers}: need at least 1")
    if not 0.2 <= args.spacing <= 1.0:
        raise UserError(f"--spacing {args.spacing}: use 0.2 to 1.0 metres")
    kw = {}
    if args.points is not None:
        kw["points"] = args.points
    # with --split each part gets its own photo folder (generate_split); the root is not a class tree
    photos = str(args.photos) if args.photos and not args.split else None
    home = HomeConfig(spacing=args.spacing, rooms=args.rooms, photo_panels=density, photo_panels_range=density_range,
                      photos=photos, label_map=None if label_map.is_default else label_map.pairs, **kw)
    return GenConfig(home=home, camera=Camera(width=args.size, height=args.size), workers=args.workers)


def run(args: argparse.Namespace) -> int:
    if args.action == "generate":
        from scenepolicy.sim.generate import generate, generate_split

        if args.split and args.homes is not None:
            raise UserError("--split default writes a fixed number of homes: leave out --homes")
        cfg = _gen_config(args)
        t0 = time.perf_counter()
        if args.split:
            parts = generate_split(args.out, cfg, photo_root=args.photos)
            n = sum(len(v) for v in parts.values())
            print(f"wrote {n} homes to {args.out} ({', '.join(f'{k}: {len(v)}' for k, v in parts.items())}) "
                  f"in {time.perf_counter() - t0:.0f} s")
            return 0
        if args.homes is None or args.homes < 1:
            raise UserError("--homes N (N >= 1) is required unless --split default")
        if not (0 <= args.first_scene and args.first_scene + args.homes - 1 <= 999):
            raise UserError(f"--first-scene {args.first_scene}: scene numbers must stay within 0..999")
        paths = generate(args.out, args.homes, args.seed, cfg, args.first_scene)
        print(f"wrote {len(paths)} homes to {args.out} in {time.perf_counter() - t0:.0f} s")
        if args.photos is None:
            print("note: no --photos, so these homes have no photo panels; the bundle in models/default was trained on "
                  "homes with them and labels bare homes less well (for like homes: --photos DIR --photo-panels 1, "
                  f"e.g. --photos {places_root() / 'val'})")
        return 0
    if args.action == "contact-sheet":
        from scenepolicy.sim.contact_sheet import point_sheet, showcase

        if args.tile < 32:
            raise UserError(f"--tile {args.tile}: use at least 32 pixels")
        if not args.showcase and len(args.home) != 1:
            raise UserError("contact-sheet: give one HOME_DIR (several only with --showcase)")
        out = showcase(args.home, args.out, args.tile) if args.showcase else point_sheet(args.home[0], args.point, args.out, args.tile)
        print(f"wrote {out} ({out.stat().st_size // 1024} KB)")
        return 0
    if args.action == "photo-pool":
        from scenepolicy.sim.photo_pool import write_holdout_pool

        counts = write_holdout_pool(args.photos, args.out, args.holdout, args.seed)
        print(f"linked {sum(counts.values())} photos into {args.out} ({', '.join(f'{k}: {v}' for k, v in counts.items())})")
        return 0
    if args.action == "paths":
        return int(paths_cli.paths_run(args) or 0)
    raise UserError(f"unknown action {args.action!r}")
