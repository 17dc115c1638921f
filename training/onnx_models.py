"""Run a method's real models for the evaluation: ONNX Runtime on a bundle's graphs, or torch on
checkpoints, behind one small interface (``training.timed_replay`` times them for ``mct``).

- ``OrtClassifier(bundle)`` / ``TorchClassifier(classifier)``: ``backbone(images) -> features``,
  ``head(features) -> probs``.
- ``OrtPolicy(bundle)`` / ``TorchPolicy(policy)``: ``q(f_prev, f_cur, prev_probs)`` (shared
  backbone; with ``backbone(images)`` when the policy has its own) or ``q_images(image_prev,
  image_cur, prev_probs)`` (two-input), ``policy_fn()`` for ``training.paper.walk``.
- ``home_arrays_for(home, classifier, policy, cache_dir)``: per-view arrays of a home computed with
  these runners (the features row is what the policy reads: the policy's own backbone where it
  has one; for a two-input policy, the row index, which its ``policy_fn`` turns back into images).

ORT sessions use ``intra_op_num_threads = threads``, one inter-op thread and
``session.intra_op.allow_spinning = "0"`` (two spinning sessions starve each other on 2 cores).
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

import numpy as np

from scenepolicy.bundle import Bundle
from scenepolicy.errors import UserError
from scenepolicy.labelling import LabellingRule
from scenepolicy.onnx_session import open_session
from scenepolicy.preprocess import InputSpec, load_array, read_array
from scenepolicy.training import array_cache
from scenepolicy.data.homes import VIEWS_PER_POINT, Home


def ort_session(path: str | Path, threads: int = 1):
    try:
        return open_session(path, threads)
    except Exception as e:  # noqa: BLE001 - a broken graph file is the user's to fix
        raise UserError(f"{path}: ONNX Runtime cannot load this graph ({str(e)[:300]}); re-export the bundle") from None


def _run(sess, feeds: dict[str, np.ndarray]) -> np.ndarray:
    names = [i.name for i in sess.get_inputs()]
    return sess.run(None, {n: np.ascontiguousarray(feeds[n], dtype=np.float32) for n in names})[0]


def _rows(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float32)
    return x.reshape(1, -1) if x.ndim == 1 else x


# --- classifiers -----------------------------------------------------------------------------


class OrtClassifier:
    def __init__(self, bundle: Bundle, threads: int = 1):
        self.bundle = bundle
        self.threads = threads
        self.labels = bundle.labels
        self.input_spec = bundle.input_spec
        self.backend = f"onnxruntime {bundle.precision}"
        self.cache_tag = "ort-" + hashlib.sha256(
            (bundle.graph("backbone").sha256 + bundle.graph("classifier_head").sha256).encode()
        ).hexdigest()[:16]
        # the backbone's features alone: bundles that share a backbone (a retargeted head) share them
        self.features_tag = "ort-backbone-" + bundle.graph("backbone").sha256[:16]

    # opened on first use: where the per-view arrays are cached the classifier never runs
    @functools.cached_property
    def _bb(self):
        return ort_session(self.bundle.graph_path("backbone"), self.threads)

    @functools.cached_property
    def _head(self):
        return ort_session(self.bundle.graph_path("classifier_head"), self.threads)

    def backbone(self, images: np.ndarray) -> np.ndarray:
        return _run(self._bb, {"image": images})

    def head(self, features: np.ndarray) -> np.ndarray:
        return _run(self._head, {"features": _rows(features)})


class TorchClassifier:
    """A ``training.classifier.SceneClassifier`` (``.backbone``, ``.head`` logits, ``.labels``)."""

    def __init__(self, classifier, threads: int = 1):
        import torch

        torch.set_num_threads(int(threads))
        self.model = classifier.eval()
        self.threads = threads
        self.labels = tuple(classifier.labels)
        self.input_spec = classifier.input_spec
        self.backend = "torch fp32 (eager)"
        from scenepolicy.training.features import state_hash

        self.cache_tag = "torch-" + state_hash(classifier)

    def backbone(self, images: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            bb = self.model.backbone
            fn = getattr(bb, "forward_features", bb)
            return fn(torch.from_numpy(np.ascontiguousarray(images, np.float32))).float().numpy()

    def head(self, features: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            return torch.softmax(self.model.head(torch.from_numpy(_rows(features))), dim=1).numpy()


# --- policies --------------------------------------------------------------------------------


class _PolicyBase:
    policy_kind: str
    uses_prev_probs: bool
    labelling: LabellingRule
    has_backbone: bool = False

    def policy_fn(self, home: Home | None = None, spec: InputSpec | None = None):
        """``policy_fn(f_prev, f_cur, prev_probs) -> q`` for ``training.paper.walk`` (rows or batches).
        For a two-input policy the "features" are view row indices of ``home``
        (``home_arrays_for`` writes them) and the images are read from disk."""
        if self.policy_kind == "shared_backbone":
            def fn(f_prev, f_cur, prev_probs):
                single = np.asarray(f_cur).ndim == 1
                q = self.q(_rows(f_prev), _rows(f_cur), _rows(prev_probs))
                return q[0] if single else q

            return fn
        if home is None or spec is None:
            raise ValueError("a two-input policy needs the home and input spec to read images")
        cache: dict[int, np.ndarray] = {}

        def image(row: int) -> np.ndarray:
            if row not in cache:
                if len(cache) > 256:
                    cache.clear()
                cache[row] = load_array(home.image_path((row // VIEWS_PER_POINT, row % VIEWS_PER_POINT)), spec)
            return cache[row]

        def fn2(f_prev, f_cur, prev_probs):
            single = np.asarray(f_cur).ndim == 1
            rp = np.asarray(f_prev, np.float64).reshape(-1).astype(int)
            rc = np.asarray(f_cur, np.float64).reshape(-1).astype(int)
            xp = np.stack([image(int(r)) for r in rp])
            xc = np.stack([image(int(r)) for r in rc])
            q = self.q_images(xp, xc, _rows(prev_probs))
            return q[0] if single else q

        return fn2


class OrtPolicy(_PolicyBase):
    """The bundle's ``policy_head`` (+ optional ``policy_backbone``) or ``policy`` graph; or a
    single ``policy_head``-style graph file (``head_path``), e.g. an exported VSM head."""

    def __init__(self, bundle: Bundle | None = None, threads: int = 1, head_path: str | Path | None = None,
                 labelling: LabellingRule | None = None, uses_prev_probs: bool | None = None):
        self.threads = threads
        if head_path is not None:
            self.policy_kind = "shared_backbone"
            self._head = ort_session(head_path, threads)
            self.labelling = labelling or LabellingRule()
        else:
            assert bundle is not None
            self.policy_kind = bundle.policy_kind
            self.labelling = bundle.labelling
            self.backend = f"onnxruntime {bundle.precision}"
            if self.policy_kind == "shared_backbone":
                self._head = ort_session(bundle.graph_path("policy_head"), threads)
                if bundle.has_graph("policy_backbone"):
                    self._bb = ort_session(bundle.graph_path("policy_backbone"), threads)
                    self.has_backbone = True
            else:
                self._pol = ort_session(bundle.graph_path("policy"), threads)
        sess = self._head if self.policy_kind == "shared_backbone" else self._pol
        names = [i.name for i in sess.get_inputs()]
        self.uses_prev_probs = "prev_probs" in names if uses_prev_probs is None else uses_prev_probs

    def backbone(self, images: np.ndarray) -> np.ndarray:
        return _run(self._bb, {"image": images})

    def q(self, f_prev, f_cur, prev_probs) -> np.ndarray:
        return _run(self._head, {"f_prev": f_prev, "f_cur": f_cur, "prev_probs": prev_probs})

    def q_images(self, x_prev, x_cur, prev_probs) -> np.ndarray:
        return _run(self._pol, {"image_prev": x_prev, "image_cur": x_cur, "prev_probs": prev_probs})


class TorchPolicy(_PolicyBase):
    """A module from ``training.paper.policy_model.load_policy``."""

    def __init__(self, policy, threads: int = 1):
        import torch

        torch.set_num_threads(int(threads))
        self.model = policy.eval()
        self.threads = threads
        self.policy_kind = policy.policy_kind
        self.uses_prev_probs = bool(policy.uses_prev_probs)
        self.labelling = policy.labelling
        self.has_backbone = self.policy_kind == "shared_backbone" and getattr(policy, "backbone", None) is not None

    def _t(self, x):
        import torch

        return torch.from_numpy(np.ascontiguousarray(x, np.float32))

    def backbone(self, images: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            return self.model.features(self._t(images)).float().numpy()

    def q(self, f_prev, f_cur, prev_probs) -> np.ndarray:
        import torch

        with torch.no_grad():
            pp = self._t(prev_probs) if self.uses_prev_probs else None
            return self.model.head(self._t(f_prev), self._t(f_cur), pp).numpy()

    def q_images(self, x_prev, x_cur, prev_probs) -> np.ndarray:
        import torch

        with torch.no_grad():
            pp = self._t(prev_probs) if self.uses_prev_probs else None
            return self.model(self._t(x_prev), self._t(x_cur), pp).numpy()


def export_vsm_head(policy, path: Path) -> Path:
    """Export a torch shared-backbone policy's head (e.g. the VSM checkpoint) to one ONNX graph
    with the bundle's ``policy_head`` tensor names, so it is timed on the same backend."""
    import torch

    from scenepolicy.training.onnx_graphs import PolicyHeadGraph, PolicyHeadProbsGraph, export_graph

    d = policy.head.cfg.feature_dim
    c = policy.head.cfg.n_labels
    if policy.uses_prev_probs:
        mod, ins, names = PolicyHeadProbsGraph(policy), (torch.zeros(2, d), torch.zeros(2, d), torch.full((2, c), 1.0 / c)), ["f_prev", "f_cur", "prev_probs"]
    else:
        mod, ins, names = PolicyHeadGraph(policy), (torch.zeros(2, d), torch.zeros(2, d)), ["f_prev", "f_cur"]
    export_graph(mod, ins, names, ["q"], path)
    return path


# --- per-view arrays -------------------------------------------------------------------------


def home_arrays_for(home: Home, classifier, policy=None, cache_dir: str | Path | None = None, batch: int = 16,
                    progress=None):
    """``HomeArrays(features, probs)`` of every view of ``home``, computed with the runners above
    (cached as ``.npy`` under ``cache_dir``, keyed by the models and the home's files).
    ``progress``: an object with ``update(n)`` (``scenepolicy.progress.progress_bar``), told
    the views done, all at once when the arrays come from the cache."""
    from types import SimpleNamespace

    n = len(home.points) * VIEWS_PER_POINT
    tag = classifier.cache_tag
    own = policy is not None and policy.has_backbone
    two = policy is not None and policy.policy_kind == "two_input"
    if own:
        tag += "-own-policy-backbone"
    key = f"{home.name}-{home.files_key()}-{tag}"
    f_path = p_path = None
    feats = probs = None
    if cache_dir is not None:
        cache_dir = Path(cache_dir)
        cache_dir.mkdir(parents=True, exist_ok=True)
        f_path, p_path = cache_dir / f"{key}.features.npy", cache_dir / f"{key}.probs.npy"
        if not own:
            feats, probs = array_cache.load_rows(f_path, n), array_cache.load_rows(p_path, n)
            if feats is None or probs is None:
                feats = probs = None
            shared_tag = getattr(classifier, "features_tag", None)
            shared = cache_dir / f"{home.name}-{home.files_key()}-{shared_tag}.features.npy" if shared_tag else None
            if feats is None and shared is not None:
                feats = array_cache.load_rows(shared, n)
                if feats is not None:  # the same backbone's features: only the head runs
                    probs = np.full((n, len(classifier.labels)), np.nan, np.float32)
                    ok = ~np.isnan(feats).any(1)
                    probs[ok] = np.concatenate([classifier.head(feats[ok][i:i + 4096]) for i in range(0, int(ok.sum()), 4096)])
                    array_cache.save(f_path, feats)
                    array_cache.save(p_path, probs)
                    if progress is not None:
                        progress.update(len(home.all_views()))
                    progress = None
    if feats is None:
        refs = home.all_views()
        feats_l, probs_l, pfeats_l = [], [], []
        for i in range(0, len(refs), batch):
            x = np.stack([read_array(home.image_path(r), classifier.input_spec) for r in refs[i : i + batch]])
            f = classifier.backbone(x)
            feats_l.append(f)
            probs_l.append(classifier.head(f))
            if own:
                pfeats_l.append(policy.backbone(x))
            if progress is not None:
                progress.update(len(x))
        rows = np.array([home.flat_index(r) for r in refs])
        feats = np.full((n, feats_l[0].shape[1]), np.nan, np.float32)
        probs = np.full((n, probs_l[0].shape[1]), np.nan, np.float32)
        feats[rows], probs[rows] = np.concatenate(feats_l), np.concatenate(probs_l)
        if own:
            pf = np.full((n, pfeats_l[0].shape[1]), np.nan, np.float32)
            pf[rows] = np.concatenate(pfeats_l)
            feats = pf
        if f_path is not None and not own:
            array_cache.save(f_path, feats)
            array_cache.save(p_path, probs)
            if getattr(classifier, "features_tag", None):
                array_cache.save(cache_dir / f"{home.name}-{home.files_key()}-{classifier.features_tag}.features.npy", feats)
    elif progress is not None:
        progress.update(len(home.all_views()))
    if two:
        feats = np.arange(n, dtype=np.float32).reshape(-1, 1)
    return SimpleNamespace(features=feats, probs=probs, labels=tuple(classifier.labels))
