"""Score a scene classifier on a folder of photos (one sub-folder per class): accuracy,
per-class recall and the confusion matrix; ``--json`` prints them as one JSON object.

``--checkpoint CKPT`` runs the torch classifier; ``--bundle DIR`` runs the bundle's ``backbone``
and ``classifier_head`` graphs with ONNX Runtime (tensor names in ``scenepolicy/bundle/schema.py``).
Both use ``scenepolicy.preprocess`` with the model's own input spec.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from scenepolicy.errors import UserError
from scenepolicy.preprocess import InputSpec
from scenepolicy.data.imagefolder import scan_image_folder


def confusion_matrix(y_true: Sequence[int], y_pred: Sequence[int], n: int) -> np.ndarray:
    cm = np.zeros((n, n), dtype=np.int64)
    np.add.at(cm, (np.asarray(y_true, int), np.asarray(y_pred, int)), 1)
    return cm  # rows = true class, columns = predicted


def summary(y_true: Sequence[int], y_pred: Sequence[int], labels: Sequence[str]) -> dict:
    cm = confusion_matrix(y_true, y_pred, len(labels))
    n = int(cm.sum())
    per_class = {lab: (float(cm[i, i] / cm[i].sum()) if cm[i].sum() else None) for i, lab in enumerate(labels)}
    return {"accuracy": float(np.trace(cm) / n) if n else 0.0, "per_class": per_class, "confusion": cm.tolist(), "n": n, "labels": list(labels)}


def format_summary(s: dict) -> str:
    labels = s["labels"]
    w = max(len(x) for x in labels) + 2
    lines = [f"accuracy {s['accuracy']:.4f} on {s['n']} images", "per-class recall:"]
    lines += [f"  {lab:<{w}}{(f'{r:.4f}' if r is not None else 'n/a')}" for lab, r in s["per_class"].items()]
    lines.append("confusion (rows = true, columns = predicted):")
    lines.append(" " * w + "".join(f"{lab[:10]:>11}" for lab in labels))
    for lab, row in zip(labels, s["confusion"]):
        lines.append(f"{lab:<{w}}" + "".join(f"{v:>11d}" for v in row))
    return "\n".join(lines)


def plot_confusion(cm: np.ndarray | list, labels: Sequence[str], path: str | Path, title: str = "") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cm = np.asarray(cm)
    norm = cm / np.maximum(cm.sum(axis=1, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(1.2 * len(labels) + 2, 1.1 * len(labels) + 1.5))
    ax.imshow(norm, cmap="Blues", vmin=0, vmax=1)
    ax.set_xticks(range(len(labels)), labels, rotation=35, ha="right")
    ax.set_yticks(range(len(labels)), labels)
    for i in range(len(labels)):
        for j in range(len(labels)):
            ax.text(j, i, f"{cm[i, j]}", ha="center", va="center", color="white" if norm[i, j] > 0.5 else "black")
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def _batched_probs(fn: Callable[[np.ndarray], np.ndarray], paths: list[Path], spec: InputSpec, batch: int) -> np.ndarray:
    from scenepolicy.progress import progress_bar

    from scenepolicy.preprocess import read_array

    out = []
    for i in progress_bar(range(0, len(paths), batch), desc="eval", unit="batches", mininterval=5.0):
        x = np.stack([read_array(p, spec) for p in paths[i : i + batch]])
        out.append(fn(x))
    return np.concatenate(out)


def checkpoint_predictor(path: str | Path):
    import torch

    from scenepolicy.training.classifier import load_classifier

    model = load_classifier(path)

    def fn(x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return model.scores(torch.from_numpy(x)).numpy()

    return fn, model.labels, model.input_spec


def bundle_predictor(root: str | Path, threads: int = 1):
    from scenepolicy.bundle import load_bundle
    from scenepolicy.onnx_session import open_session

    b = load_bundle(root)
    sb = open_session(b.graph_path("backbone"), threads)
    sh = open_session(b.graph_path("classifier_head"), threads)

    def fn(x: np.ndarray) -> np.ndarray:
        # graphs may be exported with batch 1: run one image at a time when the batch dim is fixed
        fixed = sb.get_inputs()[0].shape[0] == 1
        parts = [x[i : i + 1] for i in range(len(x))] if fixed else [x]
        probs = []
        for p in parts:
            (f,) = sb.run(["features"], {"image": p.astype(np.float32)})
            (pr,) = sh.run(["probs"], {"features": f})
            probs.append(pr)
        return np.concatenate(probs)

    return fn, b.labels, b.input_spec


def evaluate_folder(fn, labels: Sequence[str], spec: InputSpec, images: str | Path, batch: int = 32, limit_per_class: int | None = None) -> dict:
    items = scan_image_folder(images, labels)
    if limit_per_class:
        keep, seen = [], {}
        for p, y in items:
            if seen.get(y, 0) < limit_per_class:
                keep.append((p, y))
                seen[y] = seen.get(y, 0) + 1
        items = keep
    paths, y = [p for p, _ in items], [c for _, c in items]
    probs = _batched_probs(fn, paths, spec, batch)
    if probs.shape[1] != len(labels):
        raise UserError(f"the model gives {probs.shape[1]} scores but has {len(labels)} labels")
    return summary(y, probs.argmax(1).tolist(), labels)


# what a simulated view shows (home.json's per-view record) -> a name for its single-view figure
VIEW_KINDS = {
    "own_furniture": lambda v: v["own_objects"] > 0,
    "no_own_furniture": lambda v: v["own_objects"] == 0,
    "through_doorway": lambda v: bool(v["through_door"]),
    "wall_within_1m": lambda v: v["center_depth"] < 1.0,
}


def simulated_view_info(home) -> list[list[dict]] | None:
    """Per point, per view, what the simulator recorded it shows (None for real AVD homes)."""
    path = Path(home.root) / "home.json"
    if not path.is_file():
        return None
    try:
        pts = json.loads(path.read_text())["points"]
        info = [p["views"] for p in pts]
    except (ValueError, KeyError, TypeError):
        return None
    if len(info) != len(home.points) or any(len(v) != len(p.views) for v, p in zip(info, home.points)):
        return None
    return info


def evaluate_homes(fn, labels: Sequence[str], spec: InputSpec, root: str | Path, batch: int = 32, points_per_home: int | None = None) -> dict:
    """Single-view accuracy (every view against its point's label), accuracy of the most
    confident of the 12 views per point and of the mean of the 12 views' probabilities; for
    simulated homes also the single-view accuracy by what a view shows (``by_view_kind``)."""
    from scenepolicy.data.avd import load_homes

    homes = load_homes(root)
    if not homes:
        raise UserError(f"{root}: no home folders (AVD layout) found")
    yt, yp, per_home = [], [], {}
    conf_ok = mean_ok = n_pts = 0
    kind_ok = {k: 0 for k in VIEW_KINDS}
    kind_n = {k: 0 for k in VIEW_KINDS}
    for home in homes:
        missing = sorted({p.label for p in home.points} - set(labels))
        if missing:
            raise UserError(f"{home.root}: labels {missing} are not among the classifier's {list(labels)}")
        keep = list(range(len(home.points)))
        if points_per_home and len(keep) > points_per_home:
            keep = sorted(set(np.linspace(0, len(keep) - 1, points_per_home).round().astype(int).tolist()))
        pts = [home.points[i] for i in keep]
        info = simulated_view_info(home)
        paths = [home.image_path(v) for p in pts for v in p.views]
        probs = _batched_probs(fn, paths, spec, batch)
        a = 0
        h_ok = h_n = h_conf = h_mean = 0
        for i, p in zip(keep, pts):
            pr = probs[a : a + len(p.views)]
            a += len(p.views)
            y = labels.index(p.label)
            pred = pr.argmax(1)
            for v, ok in zip(info[i] if info else (), pred == y):
                for k in (k for k, shows in VIEW_KINDS.items() if shows(v)):
                    kind_n[k] += 1
                    kind_ok[k] += int(ok)
            yt += [y] * len(pred)
            yp += pred.tolist()
            h_ok += int((pred == y).sum())
            h_n += len(pred)
            h_conf += int(pred[pr.max(1).argmax()] == y)
            h_mean += int(pr.mean(0).argmax() == y)
        per_home[home.name] = {"points": len(pts), "views": h_n, "single_view": h_ok / h_n,
                               "most_confident_view": h_conf / len(pts), "mean_of_views": h_mean / len(pts)}
        conf_ok += h_conf
        mean_ok += h_mean
        n_pts += len(pts)
    s = summary(yt, yp, labels)
    s.update({"most_confident_view": conf_ok / n_pts, "mean_of_views": mean_ok / n_pts, "points": n_pts, "homes": per_home})
    if any(kind_n.values()):
        s["by_view_kind"] = {k: {"share": kind_n[k] / s["n"], "single_view": kind_ok[k] / kind_n[k] if kind_n[k] else None}
                             for k in VIEW_KINDS}
    return s


def add_arguments(parser: argparse.ArgumentParser) -> None:
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--images", help="folder with one sub-folder per class label")
    what.add_argument("--homes", help="home folder(s) in AVD layout: single-view accuracy and the most confident of the 12 views per point")
    parser.add_argument("--points-per-home", type=int, default=None, help="--homes: score only N evenly spaced scan points per home")
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="classifier checkpoint (.pt)")
    src.add_argument("--bundle", help="exported bundle folder (ONNX Runtime)")
    parser.add_argument("--labels", help="label file (one per line) or names; must equal the model's labels (any order)")
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--limit-per-class", type=int, default=None, help="score only the first N images per class")
    parser.add_argument("--threads", type=int, default=1, help="CPU threads (torch / ONNX Runtime)")
    parser.add_argument("--confusion-png", help="also write the confusion matrix as a PNG")
    parser.add_argument("--json", action="store_true", help="print {accuracy, per_class, confusion, n} as JSON")


def run(args: argparse.Namespace) -> int:
    if args.checkpoint:
        import torch

        torch.set_num_threads(max(1, args.threads))
        fn, labels, spec = checkpoint_predictor(args.checkpoint)
        src = args.checkpoint
    else:
        fn, labels, spec = bundle_predictor(args.bundle, args.threads)
        src = args.bundle
    if args.labels:
        from scenepolicy.training.classifier import read_labels_arg

        want = read_labels_arg(args.labels)
        if set(want) != set(labels) or len(want) != len(labels):
            raise UserError(
                f"{args.labels}: labels {list(want)} do not match the classifier head of {src} "
                f"({list(labels)}); fix the label file or pick the matching model"
            )
    if args.homes:
        s = evaluate_homes(fn, labels, spec, args.homes, args.batch, args.points_per_home)
        if args.json:
            print(json.dumps(s))
        else:
            print(f"{src} on {args.homes}")
            for name, h in s["homes"].items():
                print(f"  {name}: points {h['points']}, single view {h['single_view']:.4f}, most confident view {h['most_confident_view']:.4f}, mean of 12 views {h['mean_of_views']:.4f}")
            print(f"all homes: single view {s['accuracy']:.4f} (n {s['n']} views), most confident of 12 views {s['most_confident_view']:.4f}, "
                  f"mean of 12 views {s['mean_of_views']:.4f} ({s['points']} points)")
            for k, v in s.get("by_view_kind", {}).items():
                acc = "-" if v["single_view"] is None else f"{v['single_view']:.4f}"
                print(f"  views {k}: {v['share']:.1%} of views, single view {acc}")
            print(format_summary(s))
        return 0
    s = evaluate_folder(fn, labels, spec, args.images, args.batch, args.limit_per_class)
    if args.confusion_png:
        plot_confusion(s["confusion"], labels, args.confusion_png, f"{Path(args.images).name}: acc {s['accuracy']:.3f}")
    if args.json:
        print(json.dumps(s))
    else:
        print(f"{src} on {args.images}")
        print(format_summary(s))
    return 0
