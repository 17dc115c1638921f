"""Feature extraction with the one preprocessing (``scenepolicy.preprocess``), per-home cached
arrays for the policy and evaluation, and the activation cache of cached fine-tuning.

- ``extract_features(backbone, image_paths, input_spec, batch=32) -> (N, D) float32``
- ``home_arrays(home, classifier, cache_dir) -> HomeArrays(features, probs)``: rows are
  ``Home.flat_index((p, k)) = p * 12 + k``; cached as ``.npy`` keyed by a hash of the
  classifier's weights and the home folder (its image names and sizes).
- ``activation_cache(...)``: the output of the frozen first blocks of a Lite backbone for a
  list of photos (one plain copy and some augmented copies), fp16 ``.npy`` on disk.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
from PIL import Image, ImageEnhance, UnidentifiedImageError

from scenepolicy.errors import UserError
from scenepolicy.preprocess import InputSpec, read_array, to_array
from scenepolicy.training import array_cache
from scenepolicy.data.homes import VIEWS_PER_POINT, Home


def augment(img: Image.Image, spec: InputSpec, rng: np.random.Generator) -> np.ndarray:
    """Training augmentation, then the standard preprocessing: random resized crop (area
    0.35-1, aspect 3/4-4/3), horizontal flip, brightness/contrast/saturation jitter 0.25."""
    img = img.convert("RGB")
    w, h = img.size
    for _ in range(10):
        area = w * h * rng.uniform(0.35, 1.0)
        ar = np.exp(rng.uniform(np.log(3 / 4), np.log(4 / 3)))
        cw, ch = int(round(np.sqrt(area * ar))), int(round(np.sqrt(area / ar)))
        if 0 < cw <= w and 0 < ch <= h:
            x0, y0 = int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1))
            img = img.crop((x0, y0, x0 + cw, y0 + ch))
            break
    img = img.resize((spec.width, spec.height), Image.BILINEAR)
    if rng.random() < 0.5:
        img = img.transpose(Image.FLIP_LEFT_RIGHT)
    for enh in (ImageEnhance.Brightness, ImageEnhance.Contrast, ImageEnhance.Color):
        img = enh(img).enhance(float(rng.uniform(0.75, 1.25)))
    return to_array(img, spec)


def read_augmented(path: str | Path, spec: InputSpec, rng: np.random.Generator) -> np.ndarray:
    try:
        with Image.open(path) as img:
            return augment(img, spec, rng)
    except FileNotFoundError:
        raise UserError(f"{path}: image file not found") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise UserError(f"{path}: unreadable image ({e}); replace or delete the file") from None


def _batches(n: int, batch: int):
    for i in range(0, n, batch):
        yield i, min(n, i + batch)


def _progress(total: int, desc: str, enabled: bool = True):
    from scenepolicy.progress import progress_bar

    return progress_bar(total=total, desc=desc, unit="images", enabled=enabled, mininterval=5.0)


@torch.no_grad()
def run_batched(
    fn: Callable[[torch.Tensor], torch.Tensor],
    image_paths: Sequence[str | Path],
    spec: InputSpec,
    batch: int = 32,
    desc: str = "features",
    progress: bool = True,
) -> np.ndarray:
    out = None
    with _progress(len(image_paths), desc, progress) as bar:
        for a, b in _batches(len(image_paths), batch):
            x = torch.from_numpy(np.stack([read_array(p, spec) for p in image_paths[a:b]]))
            y = fn(x).float().numpy()
            if out is None:
                out = np.empty((len(image_paths),) + y.shape[1:], np.float32)
            out[a:b] = y
            bar.update(b - a)
    if out is None:
        raise UserError("no images to extract features from")
    return out


def _features_fn(backbone) -> Callable[[torch.Tensor], torch.Tensor]:
    return backbone.forward_features if hasattr(backbone, "forward_features") else backbone


def extract_features(backbone, image_paths, input_spec: InputSpec, batch: int = 32, progress: bool = False) -> np.ndarray:
    """Backbone features (N, D) float32 of images preprocessed by ``scenepolicy.preprocess``."""
    was = backbone.training
    backbone.eval()
    try:
        return run_batched(_features_fn(backbone), list(image_paths), input_spec, batch, "features", progress)
    finally:
        backbone.train(was)


# ---------------------------------------------------------------- per-home arrays


@dataclass(frozen=True)
class HomeArrays:
    features: np.ndarray  # float32 [n_points * 12, D]
    probs: np.ndarray  # float32 [n_points * 12, C]


def state_hash(module: torch.nn.Module) -> str:
    h = hashlib.sha256()
    for k, v in module.state_dict().items():
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def ort_backbone(backbone, spec: InputSpec, cache_dir: str | Path, threads: int = 2) -> Callable[[torch.Tensor], torch.Tensor]:
    """The backbone as an ONNX Runtime function (about 3x faster than torch eager on this CPU).

    Exported once per weights hash and input size into ``cache_dir`` (the graph's padding is fixed
    for one size) and checked against torch on two inputs; a mismatch above 1e-3 raises instead of
    silently caching wrong features.
    """
    from scenepolicy.onnx_session import open_session

    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    path = cache_dir / f"backbone-{state_hash(backbone)}-{spec.height}x{spec.width}.onnx"
    was = backbone.training
    backbone.eval()
    try:
        x = torch.from_numpy(np.random.default_rng(0).standard_normal((2, 3, spec.height, spec.width)).astype(np.float32))
        if not path.is_file():
            tmp = path.with_suffix(".tmp.onnx")
            torch.onnx.export(
                backbone, (x[:1],), str(tmp), input_names=["image"], output_names=["features"],
                dynamic_axes={"image": {0: "N"}, "features": {0: "N"}}, opset_version=17, dynamo=False,
            )
            os.replace(tmp, path)
        sess = open_session(path, threads)
        with torch.no_grad():
            ref = _features_fn(backbone)(x).numpy()
    finally:
        backbone.train(was)
    got = sess.run(None, {"image": x.numpy()})[0]
    if float(np.abs(got - ref).max()) > 1e-3:
        raise RuntimeError(f"ONNX Runtime backbone differs from torch by {np.abs(got - ref).max():.2e}: {path}")
    return lambda images: torch.from_numpy(sess.run(None, {"image": images.numpy()})[0])


def home_features(home: Home, backbone, spec: InputSpec, cache_dir: str | Path | None, batch: int = 32,
                  progress: bool = False, backend: str = "ort") -> np.ndarray:
    """Backbone features of every view of a home, row ``home.flat_index((p, k))`` (NaN rows for
    points with fewer than 12 views). Cached per home folder and backbone weights, so refitting
    a classifier head reuses them."""
    n_rows = len(home.points) * VIEWS_PER_POINT
    fpath = None
    if cache_dir is not None:
        cache_dir = Path(cache_dir)
        cache_dir.mkdir(parents=True, exist_ok=True)
        fpath = cache_dir / f"{home.name}-{home.files_key()}-bb{state_hash(backbone)}.features.npy"
        cached = array_cache.load_rows(fpath, n_rows)
        if cached is not None:
            return cached
    refs = home.all_views()
    paths = [home.image_path(r) for r in refs]
    if backend == "ort" and cache_dir is not None:
        fn = ort_backbone(backbone, spec, cache_dir)
    else:
        backbone.eval()
        fn = _features_fn(backbone)
    feats = run_batched(fn, paths, spec, batch, home.name, progress)
    out = np.full((n_rows, feats.shape[1]), np.nan, np.float32)
    out[np.array([home.flat_index(r) for r in refs])] = feats
    if fpath is not None:
        array_cache.save(fpath, out)
    return out


def out_of_fold_path(cache_dir: str | Path, home: Home, classifier_hash: str) -> Path:
    return Path(cache_dir) / f"{home.name}-{home.files_key()}-oof{classifier_hash}.probs.npy"


def home_arrays(home: Home, classifier, cache_dir: str | Path | None, batch: int = 32, progress: bool = False,
                out_of_fold: bool = False) -> HomeArrays:
    """Features and softmax of every view of a home, row ``home.flat_index((p, k))``.

    Features come from ``home_features`` (cached by backbone weights); the head's softmax is
    recomputed, which costs nothing next to the backbone. With ``out_of_fold``, a home the head
    was fitted on gets the probabilities of a head fitted without it (``train head`` writes
    them), when they exist.
    """
    feats = home_features(home, classifier.backbone, classifier.input_spec, cache_dir, batch, progress)
    if out_of_fold and cache_dir is not None:
        probs = array_cache.load_rows(out_of_fold_path(cache_dir, home, state_hash(classifier)), feats.shape[0])
        if probs is not None:
            return HomeArrays(feats, probs)
    was = classifier.training
    classifier.eval()
    try:
        with torch.no_grad():
            probs = torch.softmax(classifier.head(torch.from_numpy(np.nan_to_num(feats))), dim=1).numpy()
    finally:
        classifier.train(was)
    probs[np.isnan(feats[:, 0])] = np.nan
    return HomeArrays(feats, probs.astype(np.float32))


# ---------------------------------------------------------------- activation cache


def frozen_hash(backbone, upto: int) -> str:
    """Hash of the weights that the cached activations depend on (stem + blocks [0, upto))."""
    net = getattr(backbone, "net", backbone)
    h = hashlib.sha256()
    for prefix, mod in [("_conv_stem", net._conv_stem), ("_bn0", net._bn0)] + [(f"_blocks.{i}", net._blocks[i]) for i in range(upto)]:
        for k, v in mod.state_dict().items():
            h.update(f"{prefix}.{k}".encode())
            h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def activation_key(backbone, upto: int, image_paths, spec: InputSpec, copy: int, seed: int, tag: str = "") -> str:
    h = hashlib.sha256()
    h.update(json.dumps([upto, spec.to_dict(), seed, copy]).encode())
    h.update(frozen_hash(backbone, upto).encode())
    for p in image_paths:
        h.update(str(Path(p).resolve()).encode())
    return f"{tag or 'act'}-u{upto}-c{copy}-{h.hexdigest()[:16]}"


def activation_cache(
    backbone,
    upto: int,
    image_paths: Sequence[str | Path],
    spec: InputSpec,
    cache_dir: str | Path,
    copy: int,
    seed: int = 0,
    batch: int = 32,
    progress: bool = True,
    tag: str = "",
) -> np.ndarray:
    """fp16 activations after ``backbone.stem_forward(x, upto)`` for every image.

    ``copy`` 0 = the plain preprocessing; ``copy`` >= 1 = an augmented copy (seeded by
    ``seed`` and ``copy``). Saved as ``cache_dir/<key>.npy`` (memory-mapped when re-read);
    the key hashes the backbone weights, ``upto``, the spec, the file list, seed and copy.
    """
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    key = activation_key(backbone, upto, image_paths, spec, copy, seed, tag)
    path = cache_dir / f"{key}.npy"
    if path.is_file():
        return np.load(path, mmap_mode="r")
    rng = np.random.default_rng([seed, copy])
    was = backbone.training
    backbone.eval()
    out = None
    tmp = cache_dir / f"{key}.partial.npy"
    try:
        with torch.no_grad(), _progress(len(image_paths), f"cache {tag} copy {copy}", progress) as bar:
            for a, b in _batches(len(image_paths), batch):
                if copy == 0:
                    xs = [read_array(p, spec) for p in image_paths[a:b]]
                else:
                    xs = [read_augmented(p, spec, rng) for p in image_paths[a:b]]
                y = backbone.stem_forward(torch.from_numpy(np.stack(xs)), upto).half().numpy()
                if out is None:
                    out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float16, shape=(len(image_paths),) + y.shape[1:])
                out[a:b] = y
                bar.update(b - a)
    finally:
        backbone.train(was)
    if out is None:
        raise UserError("no images to cache")
    out.flush()
    del out
    os.replace(tmp, path)
    return np.load(path, mmap_mode="r")
