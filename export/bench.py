"""Inference cost of the exported graphs with ONNX Runtime on this CPU: ms per image.

``scenepolicy export bench [--backbone efficientnet_lite0] [--calib DIR] [--images DIR]``

Exports the backbone (pretrained weights where the project has them) and a classifier head,
quantises the backbone to int8 (static QDQ, per-channel, calibrated on real frames from
``--calib``), then times batch-1 inference at 1 and 2 intra-op threads with
``session.intra_op.allow_spinning = 0``: the backbone fp32 vs int8, and the classifier head on
cached features. ``--bundle DIR`` times an existing bundle's graphs instead of exporting.
Prints the machine load next to the figures: on a shared machine they are only rough.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from scenepolicy.data.places import require_places



def _time(sess, feeds: dict, repeats: int, warmup: int = 5) -> tuple[float, float]:
    names = [o.name for o in sess.get_outputs()]
    for _ in range(warmup):
        sess.run(names, feeds)
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        sess.run(names, feeds)
        ts.append((time.perf_counter() - t) * 1e3)
    ts.sort()
    return statistics.median(ts), ts[int(0.9 * (len(ts) - 1))]


def _export(args, work: Path, images) -> tuple[dict[str, Path], object]:
    from scenepolicy.export.quantize import calibration_feeds, quantize_graph

    if args.reuse and (work / "backbone.onnx").is_file() and (work / "classifier_head.onnx").is_file():
        from scenepolicy.training.backbones import input_spec

        spec = input_spec(args.backbone)
        bb_path, head_path = work / "backbone.onnx", work / "classifier_head.onnx"
        print(f"# reusing the fp32 graphs in {work}")
    else:
        bb_path, head_path, spec = _export_fp32(args, work)
    calib = images(args.calib, args.n_calib, spec)
    t = time.perf_counter()
    feeds = calibration_feeds("backbone", calib.arrays, {}, False)
    info = quantize_graph(bb_path, work / "backbone.int8.onnx", feeds, args.calibration)
    print(f"# int8 ({args.calibration}) calibration on {len(calib)} frames from {calib.source}: "
          f"{time.perf_counter() - t:.1f} s; {info['float_leading_convs']} leading convs kept float")
    return {"backbone": bb_path, "backbone_int8": work / "backbone.int8.onnx", "classifier_head": head_path}, spec


def _export_fp32(args, work: Path):
    import torch

    from scenepolicy.training.onnx_graphs import BackboneGraph, ClassifierHeadGraph, export_graph
    from scenepolicy.training.classifier import build_classifier

    torch.manual_seed(0)
    try:
        cls = build_classifier(args.backbone, pretrained=True)
    except Exception as e:  # noqa: BLE001 - weights package missing etc.: random weights still time the same
        print(f"# pretrained weights unavailable ({e}); timing random weights", file=sys.stderr)
        cls = build_classifier(args.backbone, pretrained=False)
    cls.eval()
    spec = cls.input_spec
    x = torch.randn(2, 3, spec.height, spec.width)
    t = time.perf_counter()
    bb = export_graph(BackboneGraph(cls.backbone), (x,), ["image"], ["features"], work / "backbone.onnx")
    with torch.no_grad():
        f = cls.backbone(x)
    head = export_graph(ClassifierHeadGraph(cls.head), (f,), ["features"], ["probs"], work / "classifier_head.onnx")
    print(f"# export {time.perf_counter() - t:.1f} s")
    return bb.path, head.path, spec


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backbone", default="efficientnet_lite0", help="efficientnet_lite0 (default) or resnet18")
    p.add_argument("--calib", default=None, help="real frames to calibrate int8 on (default places5/train: `make places5`)")
    p.add_argument("--images", default=None, help="held-out real frames to time and compare on (default places5/val)")
    p.add_argument("--n-calib", type=int, default=64)
    p.add_argument("--n-images", type=int, default=32, help="frames for the int8-vs-fp32 comparison")
    p.add_argument("--repeats", type=int, default=40)
    p.add_argument("--threads", default="1,2")
    p.add_argument("--bundle", default=None, help="time this bundle's backbone and classifier_head instead")
    p.add_argument("--keep", default=None, help="keep the exported graphs in this folder")
    p.add_argument("--reuse", action="store_true", help="reuse fp32 graphs already in --keep (skip the export)")
    p.add_argument("--calibration", choices=("minmax", "percentile", "entropy"), default="minmax")


def run(args: argparse.Namespace) -> int:
    if args.images is None:
        args.images = str(require_places("val"))
    if args.calib is None and not args.bundle:
        args.calib = str(require_places("train"))

    from scenepolicy.export.parity import cosine, load_image_set
    from scenepolicy.onnx_session import open_session as ort_session

    def images(src, n, spec):
        return load_image_set(src, spec, limit=n)

    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="scenepolicy-bench-") as tmp:
        work = Path(args.keep or tmp)
        work.mkdir(parents=True, exist_ok=True)
        if args.bundle:
            from scenepolicy.bundle import load_bundle

            b = load_bundle(args.bundle)
            paths = {"backbone" + ("_int8" if b.graph("backbone").file.endswith(".int8.onnx") else ""): b.graph_path("backbone"),
                     "classifier_head": b.graph_path("classifier_head")}
            spec = b.input_spec
        else:
            paths, spec = _export(args, work, images)
        frames = images(args.images, args.n_images, spec)
        sizes = {k: v.stat().st_size / 1e6 for k, v in paths.items()}
        print(f"# graphs: " + ", ".join(f"{k} {s:.1f} MB" for k, s in sizes.items()))
        x1 = frames.arrays[:1]
        if "backbone" in paths and "backbone_int8" in paths:
            s32, s8 = ort_session(paths["backbone"]), ort_session(paths["backbone_int8"])
            f32 = s32.run(["features"], {"image": frames.arrays})[0]
            f8 = s8.run(["features"], {"image": frames.arrays})[0]
            c = cosine(f32.astype(np.float64), f8.astype(np.float64))
            h = ort_session(paths["classifier_head"])
            agree = (h.run(["probs"], {"features": f32})[0].argmax(1) == h.run(["probs"], {"features": f8})[0].argmax(1)).mean()
            print(f"# int8 vs fp32 features on {len(frames)} frames: cosine mean {c.mean():.5f} min {c.min():.5f}; "
                  f"head argmax agreement {agree:.3f} (head untrained unless --bundle)")
        print(f"{'graph':18s} {'threads':>7s} {'median ms':>10s} {'p90 ms':>8s}")
        for threads in [int(t) for t in args.threads.split(",")]:
            feats = None
            for key in ("backbone", "backbone_int8"):
                if key not in paths:
                    continue
                sess = ort_session(paths[key], threads)
                med, p90 = _time(sess, {"image": x1}, args.repeats)
                feats = sess.run(["features"], {"image": x1})[0]
                print(f"{key:18s} {threads:7d} {med:10.2f} {p90:8.2f}")
            sess = ort_session(paths["classifier_head"], threads)
            med, p90 = _time(sess, {"features": feats}, args.repeats * 5)
            print(f"{'classifier_head':18s} {threads:7d} {med:10.3f} {p90:8.3f}   (on cached features)")
    load1 = os.getloadavg()
    print(f"# load average before {load0[0]:.2f}, after {load1[0]:.2f} (1 min) on {os.cpu_count()} CPUs")
    return 0

