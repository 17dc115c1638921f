"""The gate's exported graphs at work, without torch: ``GateRunner`` runs the two ONNX graphs on ONNX
Runtime, and ``home_gate_features`` gives every view's gate features of a home, cached. Kept apart
from ``training.gated.gate`` (which trains the gate, with torch) so that walking and the look-around
Gymnasium env on cached arrays never import torch."""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

import numpy as np

from scenepolicy.preprocess import InputSpec, read_array
from scenepolicy.training import array_cache
from scenepolicy.data.homes import VIEWS_PER_POINT, Home


class GateRunner:
    """The gate's two ONNX graphs on ONNX Runtime: ``features(images)``, ``probs(features)``."""

    def __init__(self, backbone: str | Path, head: str | Path | None, spec: InputSpec, threads: int = 1):
        self.spec = spec
        self.threads = threads
        self._paths = (backbone, head)
        self.cache_tag = "gate-" + hashlib.sha256(Path(backbone).read_bytes()).hexdigest()[:16] + f"-{spec.height}"

    # opened on first use: where a home's gate features are cached the backbone never runs
    @functools.cached_property
    def _bb(self):
        from scenepolicy.training.onnx_models import ort_session

        return ort_session(self._paths[0], self.threads)

    @functools.cached_property
    def _head(self):
        from scenepolicy.training.onnx_models import ort_session

        return ort_session(self._paths[1], self.threads) if self._paths[1] is not None else None

    def features(self, images: np.ndarray) -> np.ndarray:
        return self._bb.run(None, {"image": np.ascontiguousarray(images, np.float32)})[0]

    def probs(self, features: np.ndarray) -> np.ndarray:
        assert self._head is not None
        return self._head.run(None, {"features": np.ascontiguousarray(features, np.float32)})[0]


def _batched(paths: list, gate: GateRunner, batch: int = 32) -> np.ndarray:
    out = []
    for i in range(0, len(paths), batch):
        out.append(gate.features(np.stack([read_array(p, gate.spec) for p in paths[i : i + batch]])))
    return np.concatenate(out) if out else np.zeros((0, 1280), np.float32)


def home_gate_features(home: Home, gate: GateRunner, cache_dir: str | Path | None) -> np.ndarray:
    """Gate features (float32 ``[n_points * 12, 1280]``, rows ``Home.flat_index``) of every view, cached."""
    n = len(home.points) * VIEWS_PER_POINT
    path = None
    if cache_dir is not None:
        Path(cache_dir).mkdir(parents=True, exist_ok=True)
        path = Path(cache_dir) / f"{home.name}-{home.files_key()}-{gate.cache_tag}.gate.npy"
        cached = array_cache.load_rows(path, n)
        if cached is not None:
            return cached
    refs = home.all_views()
    got = _batched([home.image_path(r) for r in refs], gate)
    feats = np.full((n, got.shape[1]), np.nan, np.float32)
    feats[[home.flat_index(r) for r in refs]] = got
    if path is not None:
        array_cache.save(path, feats)
    return feats
