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
from scenepolicy.preprocess import InputSpec, load_array, to_array
from training.homes import VIEWS_PER_POINT, Home


def read_array(path: str | Path, spec: InputSpec) -> np.ndarray:
    """``load_array`` with a UserError naming the file when it is not a readable image."""
    try:
        return load_array(path, spec)
    except FileNotFoundError:
        raise UserError(f"{path}: image file not found") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise UserError(f"{path}: unreadable image ({e}); replace or delete the file") from None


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
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="img", disable=not enabled, mininterval=5.0)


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


def _home_key(home: Home) -> str:
    h = hashlib.sha256(str(Path(home.root).resolve()).encode())
    for p in home.points:
        for name in p.views:
            path = home.image_path(name)
            st = os.stat(path) if path.exists() else None
            h.update(f"{name}:{st.st_size if st else -1}:{int(st.st_mtime) if st else -1};".encode())
    return h.hexdigest()[:16]


def home_arrays(home: Home, classifier, cache_dir: str | Path | None, batch: int = 32, progress: bool = False) -> HomeArrays:
    """Features and softmax of every view of a home, row ``home.flat_index((p, k))``.

    Points with fewer than 12 views leave their missing rows as NaN. Cached under
    ``cache_dir/<home name>-<home hash>-<classifier hash>.npz`` when ``cache_dir`` is given.
    """
    n_rows = len(home.points) * VIEWS_PER_POINT
    key = f"{home.name}-{_home_key(home)}-{state_hash(classifier)}"
    fpath = ppath = None
    if cache_dir is not None:
        cache_dir = Path(cache_dir)
        cache_dir.mkdir(parents=True, exist_ok=True)
        fpath, ppath = cache_dir / f"{key}.features.npy", cache_dir / f"{key}.probs.npy"
        if fpath.is_file() and ppath.is_file():
            f, p = np.load(fpath), np.load(ppath)
            if f.shape[0] == n_rows and p.shape[0] == n_rows:
                return HomeArrays(f, p)
    refs = home.all_views()
    paths = [home.image_path(r) for r in refs]
    was = classifier.training
    classifier.eval()
    try:
        feats = run_batched(classifier.backbone, paths, classifier.input_spec, batch, home.name, progress)
        with torch.no_grad():
            probs = torch.softmax(classifier.head(torch.from_numpy(feats)), dim=1).numpy()
    finally:
        classifier.train(was)
    F_ = np.full((n_rows, feats.shape[1]), np.nan, np.float32)
    P_ = np.full((n_rows, probs.shape[1]), np.nan, np.float32)
    rows = np.array([home.flat_index(r) for r in refs])
    F_[rows], P_[rows] = feats, probs
    if fpath is not None:
        for path, arr in ((fpath, F_), (ppath, P_)):
            tmp = path.with_suffix(".tmp.npy")
            np.save(tmp, arr)
            os.replace(tmp, path)
    return HomeArrays(F_, P_)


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
