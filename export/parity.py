"""Export-time checks: do the ONNX graphs compute what the torch modules compute?

Both sides run the same chain the service runs, on the same preprocessed frames:
image -> ``backbone`` -> ``features`` -> ``classifier_head`` -> ``probs``, and the policy
(``policy_head`` on cached features, or the two-input ``policy`` on the images) on pairs
(frame i, frame i+1) with ``prev_probs`` = the probabilities of frame i. The report holds
max abs differences and argmax agreement; ``check_parity`` raises ``ParityError`` (a UserError)
when a difference passes its tolerance, so a bad export never becomes a bundle.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from scenepolicy.errors import UserError
from scenepolicy.preprocess import InputSpec, load_array

IMAGE_EXT = (".jpg", ".jpeg", ".png", ".bmp", ".webp")
SKIP_DIRS = {"high_res_depth"}  # AVD depth maps are PNGs next to the RGB views

# fp32, element-wise like numpy.allclose: |onnx - torch| <= atol + rtol * |torch|.
FP32_TOLERANCES = {
    "features": {"atol": 1e-3, "rtol": 1e-3},
    "probs": {"atol": 1e-3, "rtol": 0.0},
    "q": {"atol": 1e-3, "rtol": 1e-4},  # rtol for large constant Q (a head's masked action)
}


class ParityError(UserError):
    """The exported graphs disagree with the torch modules beyond tolerance."""


@dataclass
class ImageSet:
    """Preprocessed frames ``(N,3,H,W)`` float32, with a label index per frame where known."""

    arrays: np.ndarray
    source: str
    labels: np.ndarray | None = None  # int label index per frame, -1 where unknown
    files: tuple[str, ...] = ()

    def __len__(self) -> int:
        return int(self.arrays.shape[0])

    def describe(self) -> dict:
        d = {"source": self.source, "n_images": len(self)}
        if self.labels is not None and (self.labels >= 0).any():
            d["n_labelled"] = int((self.labels >= 0).sum())
        return d


def find_images(folder: str | Path) -> list[Path]:
    """Every image file under ``folder`` (recursively, sorted), skipping AVD depth folders."""
    folder = Path(folder)
    if not folder.exists():
        raise UserError(f"{folder}: image folder not found (give a folder of photos, a home folder or a folder of homes)")
    if folder.is_file():
        if folder.suffix.lower() in IMAGE_EXT:
            return [folder]
        raise UserError(f"{folder}: not an image file or folder")
    files = [
        p
        for p in sorted(folder.rglob("*"))
        if p.suffix.lower() in IMAGE_EXT and p.is_file() and not (SKIP_DIRS & set(p.relative_to(folder).parts[:-1]))
    ]
    if not files:
        raise UserError(f"{folder}: no images ({'/'.join(IMAGE_EXT)}) found under this folder")
    return files


def _labelled_files(folder: Path) -> list[tuple[Path, str | None]]:
    """(image, label name or None): every view of a home (or folder of homes) with its scene
    label, else every image under the folder labelled by its parent folder's name."""
    try:
        from scenepolicy.data.avd import is_home_dir, load_homes
    except ImportError:  # a serving-only install: photo folders still work
        is_home_dir = None
    if is_home_dir is not None and folder.is_dir():
        if is_home_dir(folder) or any(is_home_dir(c) for c in sorted(folder.iterdir()) if c.is_dir()):
            return [(h.image_path(ref), h.label_of(ref)) for h in load_homes(folder) for ref in h.all_views()]
    return [(f, f.parent.name) for f in find_images(folder)]


def load_image_set(
    source: "str | Path | Sequence[str | Path] | np.ndarray | ImageSet",
    spec: InputSpec,
    limit: int = 64,
    labels: Sequence[str] | None = None,
) -> ImageSet:
    """Frames for parity or calibration: a folder (or several), or already preprocessed arrays.

    From folders, ``limit`` files are taken evenly spread over the sorted list (deterministic,
    and it covers every class folder). A file whose parent folder is named like a label gets
    that label, so ``places5/val`` gives accuracy figures too; a home folder (or a folder of
    homes) gives every view with the scene label of its scan point.
    """
    if isinstance(source, ImageSet):
        return source
    if isinstance(source, np.ndarray):
        arr = np.ascontiguousarray(source, dtype=np.float32)
        if arr.ndim != 4 or arr.shape[1:] != (3, spec.height, spec.width):
            raise UserError(f"image array has shape {arr.shape}, expected (N, 3, {spec.height}, {spec.width})")
        return ImageSet(arr, source="array", labels=None)
    sources = [source] if isinstance(source, (str, Path)) else list(source)
    items: list[tuple[Path, str | None]] = []
    for s in sources:
        items += _labelled_files(Path(s))
    if limit and len(items) > limit:
        idx = np.linspace(0, len(items) - 1, limit).round().astype(int)
        items = [items[i] for i in sorted(set(idx.tolist()))]
    files = [f for f, _ in items]
    arrays = []
    for f in files:
        try:
            arrays.append(load_array(f, spec))
        except (OSError, ValueError) as e:
            raise UserError(f"{f}: cannot read this image ({e}); remove it or fix the folder") from None
    label_index = {name: i for i, name in enumerate(labels or ())}
    lab = np.array([label_index.get(name, -1) for _, name in items], dtype=np.int64)
    return ImageSet(
        np.stack(arrays).astype(np.float32),
        source=", ".join(str(s) for s in sources),
        labels=lab if (lab >= 0).any() else None,
        files=tuple(str(f) for f in files),
    )


# --------------------------------------------------------------------------------------------
# Running the chain (torch or ONNX Runtime)
# --------------------------------------------------------------------------------------------

Runner = Callable[[str, Mapping[str, np.ndarray]], np.ndarray]


def ort_runner(paths: Mapping[str, str | Path], threads: int = 1) -> Runner:
    from scenepolicy.onnx_session import open_session

    sessions = {role: open_session(p, threads) for role, p in paths.items()}

    def run(role: str, feeds: Mapping[str, np.ndarray]) -> np.ndarray:
        sess = sessions[role]
        names = [i.name for i in sess.get_inputs()]
        return sess.run(None, {n: np.ascontiguousarray(feeds[n], dtype=np.float32) for n in names})[0]

    run.sessions = sessions  # type: ignore[attr-defined]
    return run


def torch_runner(modules: Mapping[str, "object"]) -> Runner:
    """``modules``: role -> graph wrapper module (``scenepolicy.training.onnx_graphs``), inputs in graph order."""
    import inspect

    import torch

    order = {role: list(inspect.signature(m.forward).parameters) for role, m in modules.items()}

    def run(role: str, feeds: Mapping[str, np.ndarray]) -> np.ndarray:
        m = modules[role]
        with torch.no_grad():
            out = m(*(torch.from_numpy(np.ascontiguousarray(feeds[n], dtype=np.float32)) for n in order[role]))
        return out.detach().cpu().numpy().astype(np.float32)

    return run


def _batched(run: Runner, role: str, feeds: Mapping[str, np.ndarray], batch: int = 16) -> np.ndarray:
    n = next(iter(feeds.values())).shape[0]
    outs = [run(role, {k: v[i : i + batch] for k, v in feeds.items()}) for i in range(0, n, batch)]
    return np.concatenate(outs, axis=0)


def run_chain(run: Runner, roles: Sequence[str], images: np.ndarray, uses_prev_probs: bool, batch: int = 16) -> dict:
    """Features, probs and q for ``images`` through whichever graphs ``roles`` holds."""
    out: dict[str, np.ndarray] = {}
    out["features"] = _batched(run, "backbone", {"image": images}, batch)
    out["probs"] = _batched(run, "classifier_head", {"features": out["features"]}, batch)
    n = images.shape[0]
    prev_idx = np.arange(n)
    cur_idx = (prev_idx + 1) % n
    if "policy_head" in roles:
        pf = out["features"]
        if "policy_backbone" in roles:
            pf = out["policy_features"] = _batched(run, "policy_backbone", {"image": images}, batch)
        feeds = {"f_prev": pf[prev_idx], "f_cur": pf[cur_idx]}
    elif "policy" in roles:
        feeds = {"image_prev": images[prev_idx], "image_cur": images[cur_idx]}
    else:
        return out
    if uses_prev_probs:
        feeds["prev_probs"] = out["probs"][prev_idx]
    role = "policy_head" if "policy_head" in roles else "policy"
    out["q"] = _batched(run, role, feeds, batch)
    return out


# --------------------------------------------------------------------------------------------
# Comparisons
# --------------------------------------------------------------------------------------------


def _argmax_agreement(ref: np.ndarray, other: np.ndarray, margin: float = 0.0) -> tuple[float, int]:
    """Agreement of argmax; also the number of disagreements where ``ref``'s top-2 margin > margin."""
    a, b = ref.argmax(-1), other.argmax(-1)
    srt = np.sort(ref, axis=-1)
    gap = srt[:, -1] - srt[:, -2]
    return float((a == b).mean()), int(((a != b) & (gap > margin)).sum())


def cosine(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    num = (a * b).sum(-1)
    den = np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)
    return num / np.maximum(den, 1e-12)


def compare_chains(ref: dict, got: dict, tolerances: Mapping[str, Mapping[str, float]]) -> tuple[dict, list[str]]:
    """Differences ``got`` vs ``ref`` per output; ``failures`` lists what passed its tolerance."""
    report: dict = {}
    failures: list[str] = []
    for key in ("features", "policy_features", "probs", "q"):
        if key not in ref:
            continue
        r, g = ref[key].astype(np.float64), got[key].astype(np.float64)
        d = np.abs(r - g)
        diff = float(d.max())
        tol = dict(tolerances["features" if key.endswith("features") else key])
        bound = tol["atol"] + tol["rtol"] * np.abs(r)
        over = ~(d <= bound)  # NaN counts as over
        entry = {"max_abs_diff": diff, "atol": tol["atol"], "rtol": tol["rtol"], "n_over_tolerance": int(over.sum())}
        if key.endswith("features"):
            entry["max_abs_value"] = float(np.abs(r).max())
            entry["cosine_min"] = float(cosine(r, g).min())
        else:
            agree, bad = _argmax_agreement(r, g, margin=2 * tol["atol"])
            entry["argmax_agreement"] = agree
            if bad:
                failures.append(f"{key}: argmax differs on {bad} input(s) with a clear margin")
        if over.any():
            failures.append(
                f"{key}: {int(over.sum())} value(s) off by more than {tol['atol']:g} + {tol['rtol']:g}*|torch| "
                f"(max abs difference {diff:.3g})"
            )
        report[key] = entry
    return report, failures


def check_parity(
    torch_modules: Mapping[str, object],
    graph_paths: Mapping[str, str | Path],
    images: ImageSet,
    uses_prev_probs: bool,
    tolerances: Mapping[str, float] | None = None,
) -> dict:
    """ORT vs torch on ``images``; raise ParityError above tolerance, else return the report."""
    tol = {k: dict(v, **(tolerances or {}).get(k, {})) for k, v in FP32_TOLERANCES.items()}
    roles = list(graph_paths)
    ref = run_chain(torch_runner(torch_modules), roles, images.arrays, uses_prev_probs)
    got = run_chain(ort_runner(graph_paths), roles, images.arrays, uses_prev_probs)
    report, failures = compare_chains(ref, got, tol)
    result = {"reference": "torch", "runtime": _ort_version(), **images.describe(), "outputs": report}
    if failures:
        raise ParityError(
            "ONNX graphs disagree with the torch modules on "
            f"{len(images)} frames from {images.source}: " + "; ".join(failures) +
            " (the export is broken: check the module for ops the exporter mistranslates, or run "
            "with a looser --atol only if you understand why)"
        )
    result["passed"] = True
    return result


def _ort_version() -> str:
    import onnxruntime as ort

    return f"onnxruntime {ort.__version__}"
