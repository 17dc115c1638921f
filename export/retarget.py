"""``scenepolicy retarget --photos DIR --out models/NAME [--from models/default]``: a gated bundle for
your own labels, from a folder of class photos, with the look-around policy unchanged.

The labels are the sub-folders of ``--photos`` (``DIR/<label>/*.jpg``, at least 20 photos each).
Both backbones stay frozen: the photos' classifier and gate features are computed once (cached),
and only the two linear heads are fitted, each then temperature-scaled on held-out photos so that
a score means what it says. The policy is the source bundle's label-free look-around policy, whose
state has no part per label, so it serves any label set without retraining. The classifier's
int8 backbone keeps its calibration when the source's is int8 already; an fp32 source backbone (a
Places365 import: ``--classifier``) is quantised to int8 on the photos. Parity of the exported
graphs with the fitted heads is checked before anything is written.

It prints held-out accuracy per label and the calibration error before and after scaling, and
writes a confusion-matrix PNG and report.json beside the bundle's record (``--report-dir``).

    scenepolicy retarget --photos office_photos --out models/office
    scenepolicy import places365 resnet50_places365.pth.tar --mapping my_labels.txt --out runs/p365.pt
    scenepolicy retarget --photos my_photos --classifier runs/p365.pt --out models/p365
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from scenepolicy.errors import UserError

HOLDOUT = 0.25  # of each class: half calibrates the temperature, half measures it (accuracy on all of it)
WEIGHT_DECAYS = (1e-4, 1e-3, 1e-2)
HEAD_STEPS = 300


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--photos", required=True, help="class photos: DIR/<label>/*.jpg (at least 20 per label)")
    p.add_argument("--out", required=True, help="bundle folder to write (must not exist)")
    p.add_argument("--from", dest="source", default="models/default",
                   help="gated bundle whose backbones, gate and label-free policy are kept (default: %(default)s)")
    p.add_argument("--classifier", help="a classifier checkpoint (e.g. from `scenepolicy import places365`) whose backbone "
                                        "and head replace the source bundle's; its labels must be the photo folders'")
    p.add_argument("--policy", help="a label-free look-around policy checkpoint (`scenepolicy train gated --state label_free`) "
                                    "to use instead of the source bundle's")
    p.add_argument("--name", help="the bundle's name (default: the --out folder's name)")
    p.add_argument("--version", default="1.0.0", help="the bundle's version (default: %(default)s)")
    p.add_argument("--holdout", type=float, default=HOLDOUT, help="photos per label held out for calibration and the "
                   "accuracy report (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the hold-out split and the fits (default: %(default)s)")
    p.add_argument("--min-per-class", type=int, default=20, help="fewest photos a label may have (default: %(default)s)")
    p.add_argument("--cache", default="runs/cache/retarget", help="feature cache folder (default: %(default)s)")
    p.add_argument("--report-dir", help="where confusion.png and report.json go (default: runs/retarget/NAME)")
    p.add_argument("--threads", type=int, default=2, help="ONNX Runtime threads (default: %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no progress lines")


# --- features ----------------------------------------------------------------------------------


def _file_key(paths: list[Path]) -> str:
    h = hashlib.sha256()
    for p in paths:
        st = p.stat()
        h.update(f"{p.resolve()}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()[:16]


def photo_features(paths: list[Path], runners: dict, cache: Path, tag: str, progress: bool) -> dict[str, np.ndarray]:
    """``{name: [N, D]}`` features of every photo, for each ``name -> (spec, run)`` in ``runners``,
    from one decode per photo; cached per class folder under ``cache`` by its files and ``tag``
    (the graphs' hashes), so another label set drawn from the same folders reuses them."""
    from scenepolicy.progress import progress_bar

    cache.mkdir(parents=True, exist_ok=True)
    groups: dict[Path, list[Path]] = {}
    for p in paths:
        groups.setdefault(p.parent, []).append(p)
    parts: dict[str, list[np.ndarray]] = {name: [] for name in runners}
    with progress_bar(total=len(paths), desc="photo features", unit="photos", enabled=progress) as bar:
        for folder, files in groups.items():
            key = _file_key(files)
            saved = {name: cache / f"{key}-{tag}-{name}.npy" for name in runners}
            got = {name: np.load(f) for name, f in saved.items() if f.is_file()}
            if len(got) != len(runners) or any(len(v) != len(files) for v in got.values()):
                got = _features_of(files, runners, bar)
                for name, f in saved.items():
                    np.save(f, got[name])
            else:
                bar.update(len(files))
            for name in runners:
                parts[name].append(got[name])
    return {name: np.concatenate(v).astype(np.float32) for name, v in parts.items()}


def _features_of(files: list[Path], runners: dict, bar, batch: int = 32) -> dict[str, np.ndarray]:
    from PIL import Image

    from scenepolicy.preprocess import to_array

    out: dict[str, list[np.ndarray]] = {name: [] for name in runners}
    for i in range(0, len(files), batch):
        arrays: dict[str, list[np.ndarray]] = {name: [] for name in runners}
        for path in files[i:i + batch]:
            with Image.open(path) as img:
                img = img.convert("RGB")
                for name, (spec, _) in runners.items():
                    arrays[name].append(to_array(img, spec))
        for name, (_, run) in runners.items():
            out[name].append(run(np.stack(arrays[name])))
        bar.update(len(files[i:i + batch]))
    return {name: np.concatenate(v).astype(np.float32) for name, v in out.items()}


# --- heads -------------------------------------------------------------------------------------


def _split(labels: np.ndarray, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(train, calibration, evaluation) indices: ``fraction`` of each class held out, alternately
    into calibration and evaluation, so both halves hold every class."""
    from scenepolicy.data.imagefolder import holdout_split

    train, held = holdout_split(list(labels), fraction, seed)
    held = np.array(sorted(held, key=lambda i: (labels[i], i)), np.int64)
    calib, evaluate = [], []
    for c in np.unique(labels):
        idx = held[labels[held] == c]
        calib += list(idx[::2])
        evaluate += list(idx[1::2]) or list(idx[:1])
    return np.array(sorted(train), np.int64), np.array(sorted(calib), np.int64), np.array(sorted(evaluate), np.int64)


def fit_head(x: np.ndarray, y: np.ndarray, n_classes: int, tr: np.ndarray, cal: np.ndarray, seed: int):
    """A linear head on standardised features (weight decay picked by the calibration photos' log-loss),
    the standardisation folded in; returns (weight, bias) as numpy arrays."""
    from scenepolicy.training.calibration import nll
    from scenepolicy.training.refit_head import fit_linear_head

    mean, std = x[tr].mean(0), x[tr].std(0) + 1e-6
    z = ((x - mean) / std).astype(np.float32)
    w = np.full(len(tr), 1.0 / len(tr), np.float32)
    best = None
    for wd in WEIGHT_DECAYS:
        lin = fit_linear_head(z[tr], y[tr].astype(np.int64), w, n_classes, wd, HEAD_STEPS, seed)
        wt, bt = lin.weight.detach().numpy().astype(np.float64), lin.bias.detach().numpy().astype(np.float64)
        loss = nll(z[cal] @ wt.T + bt, y[cal])
        if best is None or loss < best[0]:
            best = (loss, wd, wt, bt)
    _, wd, wt, bt = best
    weight = wt / std[None, :]
    bias = bt - weight @ mean
    return weight, bias, wd


def calibrated(weight, bias, x, y, cal, ev) -> tuple[np.ndarray, np.ndarray, dict]:
    """Temperature-scale the head on the calibration photos; ECE before and after on the evaluation photos."""
    from scenepolicy.training.calibration import expected_calibration_error, fit_temperature, fold_temperature, softmax

    logits = x.astype(np.float64) @ weight.T + bias
    t = fit_temperature(logits[cal], y[cal])
    w2, b2 = fold_temperature(weight, bias, t)
    info = {"temperature": t, "ece_before": expected_calibration_error(softmax(logits[ev]), y[ev]),
            "ece_after": expected_calibration_error(softmax(logits[ev] / t), y[ev]),
            "n_calibration": int(len(cal)), "n_evaluation": int(len(ev))}
    return w2, b2, info


def export_head(weight: np.ndarray, bias: np.ndarray, path: Path) -> None:
    import torch

    from scenepolicy.training.gated.gate import export_gate_head

    lin = torch.nn.Linear(weight.shape[1], weight.shape[0])
    with torch.no_grad():
        lin.weight.copy_(torch.from_numpy(weight.astype(np.float32)))
        lin.bias.copy_(torch.from_numpy(bias.astype(np.float32)))
    export_gate_head(lin, path)  # features -> softmax(linear): the same graph for both heads


def _head_parity(path: Path, weight, bias, x: np.ndarray) -> dict:
    from scenepolicy.training.calibration import softmax
    from scenepolicy.training.onnx_models import ort_session

    ref = softmax(x.astype(np.float64) @ weight.T + bias)
    got = ort_session(path, 1).run(None, {"features": np.ascontiguousarray(x, np.float32)})[0]
    return {"n": int(len(x)), "max_abs_diff": float(np.abs(ref - got).max()),
            "argmax_agreement": float((ref.argmax(1) == got.argmax(1)).mean())}


# --- report ------------------------------------------------------------------------------------


def confusion(y: np.ndarray, pred: np.ndarray, n: int) -> np.ndarray:
    m = np.zeros((n, n), np.int64)
    np.add.at(m, (y, pred), 1)
    return m


def plot_confusion(m: np.ndarray, labels: tuple[str, ...], title: str, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(labels)
    size = min(24.0, max(4.5, 0.45 * n + 2.5))
    fig, ax = plt.subplots(figsize=(size, size))
    rows = m / np.maximum(1, m.sum(1, keepdims=True))
    ax.imshow(rows, cmap="Blues", vmin=0, vmax=1)
    if n <= 40:
        ax.set_xticks(range(n), labels, rotation=60, ha="right", fontsize=8)
        ax.set_yticks(range(n), labels, fontsize=8)
        for i in range(n):
            for j in range(n):
                if m[i, j]:
                    ax.text(j, i, str(m[i, j]), ha="center", va="center", fontsize=7,
                            color="white" if rows[i, j] > 0.5 else "black")
    ax.set(xlabel="predicted", ylabel="true")
    ax.set_title(title, fontsize=10, wrap=True)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=100)
    plt.close(fig)


# --- sources -----------------------------------------------------------------------------------


def label_free_policy(src) -> tuple[str, dict]:
    """(graph role, manifest policy fields) of the source bundle's label-free look-around policy."""
    from scenepolicy import gated_state as G

    if src.policy_kind != "gated":
        raise UserError(f"--from {src.root}: policy kind {src.policy_kind!r}; retarget keeps a gated bundle's look-around "
                        "policy (models/default is one)")
    p = src.manifest.policy
    if G.label_free([name for name, _ in p.state_layout]):
        return "lookaround_head", {"state_dim": p.state_dim, "state_layout": [list(x) for x in p.state_layout],
                                   "default_price": p.default_price.model_dump()}
    if p.label_free is None:
        raise UserError(f"--from {src.root}: its look-around policy reads one value per label ({len(src.labels)} labels) and "
                        "the bundle has no label-free policy beside it; use a bundle that has one (models/default does)")
    alt = p.label_free
    return "lookaround_head_label_free", {"state_dim": alt.state_dim, "state_layout": [list(x) for x in alt.state_layout],
                                          "default_price": alt.default_price.model_dump()}


def _policy_checkpoint(path: str) -> tuple:
    """(net, manifest policy fields) of a label-free policy checkpoint."""
    from scenepolicy import gated_state as G
    from scenepolicy.training.gated.train_gated import load_gated_policy

    net, ck = load_gated_policy(path)
    names = tuple(str(n) for n, _ in ck["state_layout"])
    if not G.label_free(names) or G.known_layout(ck["state_layout"], len(ck["labels"])) is None:
        raise UserError(f"--policy {path}: its state has a part per label; retarget needs a label-free policy "
                        "(scenepolicy train gated --state label_free)")
    price = [float(v) for v in ck["default_price"]]
    return net, {"state_dim": ck["state_dim"], "state_layout": [list(x) for x in ck["state_layout"]],
                 "default_price": {"run": price[0], "turn": price[1]}}


def _export_policy(net, state_dim: int, path: Path, ckpt: str) -> None:
    from scenepolicy import gated_state as G
    from scenepolicy.export.gated_bundle import _parity
    from scenepolicy.training.onnx_graphs import export_lookaround_head

    export_lookaround_head(net, state_dim, path)
    parity = _parity(net, path, 5, G.LABEL_FREE_PARTS, 256)
    if parity["max_abs_diff"] > 1e-3 or parity["argmax_agreement"] < 0.99:
        raise UserError(f"--policy {ckpt}: the exported policy head disagrees with torch ({parity}); nothing written")


def _checkpoint_backbone(args, tmp: Path, labels: tuple[str, ...], calib_paths: list[Path], held_paths: list[Path]):
    """Export ``--classifier``'s backbone (fp32, then int8 calibrated on the photos) and its head; returns
    (backbone file, backbone precision, head weight and bias or None, input spec, quantisation record)."""
    import torch

    from scenepolicy.export.parity import ImageSet
    from scenepolicy.export.quantize import calibration_feeds, check_int8, compare_precisions, quantize_graph
    from scenepolicy.preprocess import read_array
    from scenepolicy.training.classifier import load_classifier
    from scenepolicy.training.onnx_graphs import export_graph

    clf = load_classifier(args.classifier)
    if tuple(clf.labels) != tuple(labels):
        raise UserError(f"--classifier {args.classifier}: its labels {list(clf.labels)[:8]}{' ...' if len(clf.labels) > 8 else ''} "
                        f"differ from the photo folders' {list(labels)[:8]}; name the folders as its labels (or map them "
                        "with `scenepolicy import places365 --mapping`)")
    spec = clf.input_spec

    class _Backbone(torch.nn.Module):
        def __init__(self, m):
            super().__init__()
            self.m = m

        def forward(self, image):
            return self.m.backbone(image)

    fp32 = tmp / "backbone.fp32.onnx"
    export_graph(_Backbone(clf.eval()), [torch.zeros(2, 3, spec.height, spec.width)], ["image"], ["features"], fp32)
    calib = np.stack([read_array(p, spec) for p in calib_paths])
    int8 = tmp / "backbone.int8.onnx"
    feeds = calibration_feeds("backbone", calib, {"backbone": fp32}, False)
    qinfo = {"graphs": {"backbone": quantize_graph(fp32, int8, feeds, "minmax")}}
    held = ImageSet(np.stack([read_array(p, spec) for p in held_paths]), "held-out photos", None, tuple(str(p) for p in held_paths))
    head = tmp / "head.check.onnx"
    weight = clf.head.weight.detach().numpy().astype(np.float64) if hasattr(clf.head, "weight") else None
    bias = clf.head.bias.detach().numpy().astype(np.float64) if hasattr(clf.head, "bias") else None
    if weight is None:
        raise UserError(f"--classifier {args.classifier}: its head groups several source classes per label; "
                        "import it with one source class per label, or let retarget fit the head (leave out --classifier)")
    export_head(weight, bias, head)
    qinfo["agreement"] = compare_precisions({"backbone": fp32, "classifier_head": head}, {"backbone": int8, "classifier_head": head},
                                            held, False, labels)
    check_int8(qinfo["agreement"])
    fp32.unlink()
    head.unlink()
    qinfo["calibration_photos"] = len(calib_paths)
    return int8, "int8", (weight, bias), spec, qinfo


def run(args: argparse.Namespace) -> int:
    from scenepolicy.bundle import check_version, load_bundle
    from scenepolicy.data.class_photos import check_readable, class_folders
    from scenepolicy.export import provenance as P
    from scenepolicy.export.bundle_builder import _swap_in
    from scenepolicy.progress import progress_bar
    from scenepolicy.training.calibration import softmax
    from scenepolicy.training.onnx_models import ort_session

    t0 = time.perf_counter()
    out = Path(args.out)
    if out.exists():
        raise UserError(f"--out {out}: already exists; choose a new folder (retarget never overwrites a bundle)")
    check_version(args.version)
    name = args.name or out.name
    if not 0.05 <= args.holdout <= 0.5:
        raise UserError(f"--holdout {args.holdout}: use a fraction from 0.05 to 0.5")
    src = load_bundle(args.source)
    policy_ckpt = _policy_checkpoint(args.policy) if args.policy else None
    policy_role, policy = label_free_policy(src) if policy_ckpt is None else ("checkpoint", policy_ckpt[1])
    labels, items = class_folders(args.photos, args.min_per_class)
    paths = [p for p, _ in items]
    y = np.array([c for _, c in items], np.int64)
    progress = not args.no_progress
    print(f"{len(paths)} photos of {len(labels)} labels in {args.photos}: "
          + ", ".join(f"{lab} {int((y == i).sum())}" for i, lab in enumerate(labels[:12])) + (" ..." if len(labels) > 12 else ""), flush=True)
    with progress_bar(paths, desc="checking photos", unit="photos", enabled=progress) as it:
        for p in it:
            check_readable(p)
    tr, cal, ev = _split(y, args.holdout, args.seed)
    held = np.sort(np.concatenate([cal, ev]))
    parent = out.parent if out.parent.exists() else None
    if parent is None:
        out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.build-", dir=out.parent))
    report_dir = Path(args.report_dir or Path("runs/retarget") / name)
    try:
        gate_spec = src.gate_spec
        gate_bb = ort_session(src.graph_path("gate_backbone"), args.threads)
        quant = src.read_provenance().get("quantization")
        if args.classifier:
            calib_idx = tr[np.linspace(0, len(tr) - 1, min(len(tr), 32)).astype(int)]
            bb_file, bb_precision, fixed_head, spec, quant = _checkpoint_backbone(
                args, tmp, labels, [paths[i] for i in calib_idx], [paths[i] for i in held[:32]])
            bb_path = bb_file
            bb_sha = hashlib.sha256(bb_path.read_bytes()).hexdigest()
        else:
            fixed_head = None
            spec = src.input_spec
            bb_path = src.graph_path("backbone")
            bb_precision = src.graph("backbone").precision
            bb_sha = src.graph("backbone").sha256
        clf_bb = ort_session(bb_path, args.threads)
        runners = {"classifier": (spec, lambda x: clf_bb.run(None, {"image": x})[0]),
                   "gate": (gate_spec, lambda x: gate_bb.run(None, {"image": x})[0])}
        tag = hashlib.sha256((bb_sha + src.graph("gate_backbone").sha256 + f"{spec}{gate_spec}").encode()).hexdigest()[:16]
        t_feat = time.perf_counter()
        feats = photo_features(paths, runners, Path(args.cache), tag, progress)
        t_feat = time.perf_counter() - t_feat
        fits = {}
        heads = {}
        for role, key in (("classifier_head", "classifier"), ("gate_head", "gate")):
            x = feats[key]
            if role == "classifier_head" and fixed_head is not None:
                w, b, wd = fixed_head[0], fixed_head[1], None
            else:
                w, b, wd = fit_head(x, y, len(labels), tr, cal, args.seed)
            w2, b2, cal_info = calibrated(w, b, x, y, cal, ev)
            export_head(w2, b2, tmp / f"{role}.onnx")
            parity = _head_parity(tmp / f"{role}.onnx", w2, b2, x[held])
            if parity["max_abs_diff"] > 1e-4 or parity["argmax_agreement"] < 1.0:
                raise UserError(f"the exported {role} disagrees with the fitted head ({parity}); nothing written")
            pred = softmax(x[held].astype(np.float64) @ w2.T + b2).argmax(1)
            fits[role] = {"weight_decay": wd, "fitted": fixed_head is None or role == "gate_head", **cal_info,
                          "heldout_accuracy": float((pred == y[held]).mean()), "parity": parity}
            heads[role] = (w2, b2, pred)
        # end to end on held-out photos: the written backbone + head graphs against the cached features' path
        chain = _chain_parity(bb_path, tmp / "classifier_head.onnx", [paths[i] for i in held[:32]], spec, heads["classifier_head"][2][:32])
        if chain["argmax_agreement"] < 0.95:
            raise UserError(f"the bundle's backbone and head disagree with the cached features on held-out photos ({chain}); nothing written")
        pred = heads["classifier_head"][2]
        yh = y[held]
        per_class = {lab: float((pred[yh == i] == i).mean()) for i, lab in enumerate(labels)}
        m = confusion(yh, pred, len(labels))
        acc = float((pred == yh).mean())
        plot_confusion(m, labels, f"{name}: held-out photos\naccuracy {acc:.3f} (n={len(yh)})", report_dir / "confusion.png")

        graphs = {"backbone": {"file": "backbone.int8.onnx" if bb_precision == "int8" else "backbone.onnx", "precision": bb_precision},
                  "classifier_head": {"file": "classifier_head.onnx", "precision": "fp32"},
                  "gate_backbone": {"file": src.graph("gate_backbone").file, "precision": src.graph("gate_backbone").precision},
                  "gate_head": {"file": "gate_head.onnx", "precision": "fp32"},
                  "lookaround_head": {"file": "lookaround_head.onnx", "precision": "fp32"}}
        if Path(bb_path).parent != tmp:  # --classifier's backbone was written there already, as backbone.int8.onnx
            shutil.copy2(bb_path, tmp / graphs["backbone"]["file"])
        shutil.copy2(src.graph_path("gate_backbone"), tmp / graphs["gate_backbone"]["file"])
        if policy_ckpt is None:
            shutil.copy2(src.graph_path(policy_role), tmp / "lookaround_head.onnx")
        else:
            _export_policy(policy_ckpt[0], policy["state_dim"], tmp / "lookaround_head.onnx", args.policy)
        precision = "int8" if "int8" in {g["precision"] for g in graphs.values()} else "fp32"
        manifest = {
            "name": name, "version": args.version, "labels": list(labels),
            "input": src.manifest.input.model_dump() if not args.classifier else _spec_dict(spec), "gate": {"input": src.manifest.gate.input.model_dump()},
            "policy": {"kind": "gated", "name": "label_free", "max_views": src.manifest.policy.max_views, **policy},
            "labelling": src.manifest.labelling.model_dump(), "precision": precision, "graphs": graphs,
        }
        src_prov = src.read_provenance()
        photo_counts = {lab: int((y == i).sum()) for i, lab in enumerate(labels)}
        retarget = {"photos": str(args.photos), "labels": list(labels), "photos_per_label": photo_counts,
                    "split": {"train": int(len(tr)), "calibration": int(len(cal)), "evaluation": int(len(ev)), "seed": args.seed,
                              "holdout": args.holdout},
                    "heads": fits, "heldout_accuracy": acc, "heldout_accuracy_per_label": per_class,
                    "source_bundle": f"{src.name} {src.version}",
                    "policy": f"{src.name} {src.version}'s {policy_role}" if policy_ckpt is None else f"checkpoint {args.policy}",
                    "classifier_checkpoint": args.classifier, "end_to_end_parity": chain}
        training = P.relative(P.jsonable({**(src_prov.get("training") or {}), "retarget": retarget}))
        networks, data = P.describe(manifest, training)
        provenance = {
            "created": P.now(),
            "steps": list(src_prov.get("steps") or []) + [P.step(P.command_line("scenepolicy retarget", args), out_dir=out)],
            "networks": networks, "data": data,
            "sources": P.relative({**(src_prov.get("sources") or {}), "retarget_from": f"{args.source} ({src.name} {src.version})",
                                   "photos": str(args.photos), **({"classifier": args.classifier} if args.classifier else {})}),
            "graphs": {"backbone": {"copied_from": f"{src.name} {src.version}"} if not args.classifier else
                       {"exported_from": "the --classifier checkpoint, int8 calibrated on the photos"},
                       "classifier_head": {"fitted_on": "the photos" if not args.classifier else "the checkpoint's head, temperature-scaled"},
                       "gate_backbone": {"copied_from": f"{src.name} {src.version}"},
                       "gate_head": {"fitted_on": "the photos"},
                       "lookaround_head": {"copied_from": f"{src.name} {src.version} ({policy_role})"} if policy_ckpt is None
                       else {"exported_from": args.policy}},
            "parity": {"passed": True, "classifier_head": fits["classifier_head"]["parity"], "gate_head": fits["gate_head"]["parity"],
                       "end_to_end": chain},
            "quantization": quant if precision == "int8" else None,
            "training": training,
            "exported_with": P.tool_versions(),
        }
        P.write_bundle_files(tmp, manifest, provenance)
        load_bundle(tmp)
        report = {"bundle": str(out), "seconds": time.perf_counter() - t0, "feature_seconds": t_feat, **retarget,
                  "confusion": m.tolist()}
        report_dir.mkdir(parents=True, exist_ok=True)
        (report_dir / "report.json").write_text(json.dumps(P.jsonable(report), indent=1) + "\n")
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _swap_in(tmp, out)
    width = max(len(lab) for lab in labels[:40])
    print(f"held-out accuracy {acc:.3f} on {len(yh)} photos; per label:")
    for lab, a in list(per_class.items())[:40]:
        print(f"  {lab:<{width}}  {a:.3f}  (n={int((yh == labels.index(lab)).sum())})")
    if len(labels) > 40:
        print(f"  ... {len(labels) - 40} more in {report_dir / 'report.json'}")
    for role in ("classifier_head", "gate_head"):
        f = fits[role]
        print(f"{role}: temperature {f['temperature']:.3f}, calibration error (ECE) {f['ece_before']:.3f} -> {f['ece_after']:.3f} "
              f"on {f['n_evaluation']} photos; held-out accuracy {f['heldout_accuracy']:.3f}")
    print(f"wrote {out} ({len(labels)} labels, policy {policy_role} of {src.name} {src.version}); confusion matrix "
          f"{report_dir / 'confusion.png'}; {time.perf_counter() - t0:.0f} s (features {t_feat:.0f} s)")
    return 0


def _spec_dict(spec) -> dict:
    return {"height": spec.height, "width": spec.width, "mean": list(spec.mean), "std": list(spec.std),
            "color_order": spec.color_order, "layout": spec.layout, "resize": spec.resize, "value_range": "0-255"}


def _chain_parity(backbone: Path, head: Path, photos: list[Path], spec, expected: np.ndarray) -> dict:
    from scenepolicy.preprocess import read_array
    from scenepolicy.training.onnx_models import ort_session

    bb, hd = ort_session(backbone, 1), ort_session(head, 1)
    x = np.stack([read_array(p, spec) for p in photos])
    probs = hd.run(None, {"features": bb.run(None, {"image": x})[0]})[0]
    return {"n": len(photos), "argmax_agreement": float((probs.argmax(1) == expected).mean())}
