"""ONNX Runtime sessions for one bundle, created once per process.

Thread count is set deliberately and intra/inter-op spinning is off (two spinning sessions on
two cores starve each other). Execution providers: the settings' list, else TensorRT, CUDA, CPU
in that order, keeping those this onnxruntime build has; the *active* providers are read back from
each session (ORT silently falls back to CPU when CUDA/TensorRT fail to load), logged, and
reported by /readyz. A warm-up inference over every graph runs before the service is ready.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
from PIL import Image

from scenepolicy.actions import N_ACTIONS
from scenepolicy.bundle import Bundle, BundleError, load_bundle
from scenepolicy.labelling import uniform
from scenepolicy.onnx_session import open_session
from scenepolicy.preprocess import InputSpec, resize_crop

log = logging.getLogger("scenepolicy.service")

PREFERENCE = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")
EXPECTED = {
    "backbone": ({"image"}, {"features"}),
    "policy_backbone": ({"image"}, {"features"}),
    "classifier_head": ({"features"}, {"probs"}),
    "policy_head": ({"f_prev", "f_cur"}, {"q"}),
    "policy": ({"image_prev", "image_cur"}, {"q"}),
    "gate_backbone": ({"image"}, {"features"}),
    "gate_head": ({"features"}, {"probs"}),
    "lookaround_head": ({"state"}, {"q"}),
}
POLICY_ROLE = {"shared_backbone": "policy_head", "two_input": "policy", "gated": "lookaround_head"}
_NP_TYPES = {"tensor(float)": np.float32, "tensor(float16)": np.float16, "tensor(double)": np.float64}


def choose_providers(requested: list[str] | None, bundle: Bundle, trt_cache: Path) -> list:
    available = ort.get_available_providers()
    wanted = list(requested) if requested else list(bundle.providers or PREFERENCE)
    missing = [p for p in wanted if p not in available]
    if requested and missing:
        log.warning("execution providers %s requested but not in this onnxruntime build (has %s)", missing, available)
    chosen = [p for p in wanted if p in available]
    if "CPUExecutionProvider" not in chosen:
        chosen.append("CPUExecutionProvider")
    out: list = []
    for p in chosen:
        if p == "TensorrtExecutionProvider":
            trt_cache.mkdir(parents=True, exist_ok=True)
            opts = {"trt_engine_cache_enable": "True", "trt_engine_cache_path": str(trt_cache)}
            if bundle.precision == "fp16":
                opts["trt_fp16_enable"] = "True"
            out.append((p, opts))
        else:
            out.append(p)
    return out


class Runtime:
    """Bundle + sessions. All methods take one image / feature vector (batch 1) and are thread-safe."""

    def __init__(self, bundle: Bundle | str | Path, threads: int = 1, providers: list[str] | None = None,
                 trt_cache_dir: Path | None = None):
        self.bundle = bundle if isinstance(bundle, Bundle) else load_bundle(bundle)
        b = self.bundle
        self.spec: InputSpec = b.input_spec
        self.labels = b.labels
        self.rule = b.labelling
        self.kind = b.policy_kind
        self.threads = threads
        self.provider_request = choose_providers(providers, b, trt_cache_dir or (b.root / "trt_cache"))
        self.sessions: dict[str, ort.InferenceSession] = {}
        self.active_providers: dict[str, list[str]] = {}
        roles = ["backbone", "classifier_head", POLICY_ROLE[self.kind]]
        if self.kind == "shared_backbone" and b.has_graph("policy_backbone"):
            roles.append("policy_backbone")
        if self.kind == "gated":
            roles += ["gate_backbone", "gate_head"]
            self.gate_spec: InputSpec = b.gate_spec
            self.default_price = b.default_price
            self.state_dim = b.state_dim
            self.state_parts = b.state_parts
        for role in roles:
            self.sessions[role] = self._open(role)
        pol = self.sessions[POLICY_ROLE[self.kind]]
        self.uses_prev_probs = "prev_probs" in {i.name for i in pol.get_inputs()}
        self.separate_policy_backbone = "policy_backbone" in self.sessions
        self.ready = False
        self.warmup_ms: float | None = None
        self.feature_dim: int | None = None

    def _open(self, role: str) -> ort.InferenceSession:
        path = self.bundle.graph_path(role)
        try:
            sess = open_session(path, self.threads, self.provider_request)
        except Exception as e:  # ORT raises its own exception types for unreadable graphs
            raise BundleError(f"{path}: ONNX Runtime cannot load graph {role!r} ({type(e).__name__}: {e}); re-export the bundle") from None
        ins = {i.name for i in sess.get_inputs()}
        outs = {o.name for o in sess.get_outputs()}
        need_in, need_out = EXPECTED[role]
        allowed_in = need_in | ({"prev_probs"} if role in ("policy_head", "policy") else set())
        if not need_in <= ins or not ins <= allowed_in or not need_out <= outs:
            raise BundleError(f"{path}: graph {role!r} has inputs {sorted(ins)} and outputs {sorted(outs)}; "
                              f"expected inputs {sorted(need_in)} (+ optional prev_probs for a policy) and outputs {sorted(need_out)}")
        self.active_providers[role] = list(sess.get_providers())
        return sess

    # --- graph calls ------------------------------------------------------------------------------
    def _run(self, role: str, out: str, feeds: dict[str, np.ndarray]) -> np.ndarray:
        sess = self.sessions[role]
        typed = {}
        for i in sess.get_inputs():
            typed[i.name] = np.ascontiguousarray(feeds[i.name], dtype=_NP_TYPES.get(i.type, np.float32))
        return np.asarray(sess.run([out], typed)[0], dtype=np.float32)

    def crop(self, img: Image.Image) -> np.ndarray:
        """Resized, centre-cropped RGB uint8 (H, W, 3): what two-input sessions cache."""
        return np.asarray(resize_crop(img, self.spec.height, self.spec.width), dtype=np.uint8)

    def normalise(self, crop: np.ndarray, spec: InputSpec | None = None) -> np.ndarray:
        """uint8 (H, W, 3) -> float32 (3, H, W), the same arithmetic as scenepolicy.preprocess.to_array
        (with the classifier's spec unless another is given): one float32 copy, already in channel
        order, then the subtraction and the division in place."""
        spec = spec or self.spec
        arr = np.asarray(crop).transpose(2, 0, 1).astype(np.float32, order="C")
        arr -= np.asarray(spec.mean, np.float32)[:, None, None]
        arr /= np.asarray(spec.std, np.float32)[:, None, None]
        return arr

    def features(self, x: np.ndarray) -> np.ndarray:
        return self._run("backbone", "features", {"image": x[None]})[0]

    def policy_features(self, x: np.ndarray, backbone_features: np.ndarray | None = None) -> np.ndarray:
        if self.separate_policy_backbone:
            return self._run("policy_backbone", "features", {"image": x[None]})[0]
        return backbone_features if backbone_features is not None else self.features(x)

    def gate_crop(self, img: Image.Image) -> np.ndarray:
        """The frame resized and centre-cropped to the gate's input, uint8 (h, w, 3)."""
        return np.asarray(resize_crop(img, self.gate_spec.height, self.gate_spec.width), dtype=np.uint8)

    def gate(self, crop: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The gate on one frame at the gate's size (``gate_crop``): (features, scene probabilities)."""
        x = self.normalise(crop, self.gate_spec)
        f = self._run("gate_backbone", "features", {"image": x[None]})[0]
        return f, self._run("gate_head", "probs", {"features": f[None]})[0]

    def lookaround_q(self, state: np.ndarray) -> np.ndarray:
        return self._run("lookaround_head", "q", {"state": np.asarray(state, np.float32).reshape(1, -1)})[0]

    def classify(self, features: np.ndarray) -> np.ndarray:
        return self._run("classifier_head", "probs", {"features": features[None]})[0]

    def q_values(self, prev: np.ndarray, cur: np.ndarray, prev_probs: np.ndarray) -> np.ndarray:
        """prev/cur: policy features (shared_backbone) or normalised images (two_input)."""
        if self.kind == "shared_backbone":
            feeds = {"f_prev": prev[None], "f_cur": cur[None]}
            role = "policy_head"
        else:
            feeds = {"image_prev": prev[None], "image_cur": cur[None]}
            role = "policy"
        if self.uses_prev_probs:
            feeds["prev_probs"] = np.asarray(prev_probs, np.float32)[None]
        return self._run(role, "q", feeds)[0]

    # --- warm-up ------------------------------------------------------------------------------------
    def warmup(self) -> float:
        """Run every graph once (builds TensorRT/CUDA kernels) and check the output shapes."""
        t0 = time.perf_counter()
        x = self.normalise(np.full((self.spec.height, self.spec.width, 3), 127, np.uint8))
        root = self.bundle.root
        try:
            f = self.features(x)
            probs = self.classify(f)
            if self.kind == "gated":
                from scenepolicy import gated_state as G

                _, gp = self.gate(np.full((self.gate_spec.height, self.gate_spec.width, 3), 127, np.uint8))
                q = self.lookaround_q(G.placeholder_state(gp, self.default_price, self.state_parts))
            else:
                pf = self.policy_features(x, f)
                prev = pf if self.kind == "shared_backbone" else x
                q = self.q_values(prev, prev, uniform(len(self.labels)))
        except BundleError:
            raise
        except Exception as e:
            raise BundleError(f"{root}: warm-up inference failed ({type(e).__name__}: {e}); the graphs do not fit together: re-export the bundle") from None
        if f.ndim != 1:
            raise BundleError(f"{root}: backbone features have shape {list(f.shape)} per image; expected a vector")
        if probs.shape != (len(self.labels),):
            raise BundleError(f"{root}: classifier gives {probs.shape[0]} probabilities but the manifest lists {len(self.labels)} labels")
        if q.shape != (N_ACTIONS,):
            raise BundleError(f"{root}: policy gives {q.shape[0]} Q values; expected {N_ACTIONS}")
        if not (np.all(np.isfinite(probs)) and np.all(np.isfinite(q))):
            raise BundleError(f"{root}: warm-up produced non-finite outputs")
        self.feature_dim = int(f.shape[0])
        self.warmup_ms = (time.perf_counter() - t0) * 1000.0
        self.ready = True
        return self.warmup_ms

    @property
    def provider(self) -> str:
        return self.active_providers[POLICY_ROLE[self.kind]][0]

    def describe(self) -> dict:
        b = self.bundle
        return {"name": b.name, "version": str(b.version), "policy_kind": b.policy_kind, "precision": b.precision}

    def log_start(self) -> None:
        log.info("bundle %s version %s (%s, %s) from %s; labels %s; threads %d (spinning off)",
                 self.bundle.name, self.bundle.version, self.kind, self.bundle.precision, self.bundle.root,
                 list(self.labels), self.threads)
        requested = [p if isinstance(p, str) else p[0] for p in self.provider_request]
        for role, active in self.active_providers.items():
            log.info("graph %s: active providers %s (requested %s)", role, active, requested)
            if active[0] != requested[0]:
                log.warning("graph %s runs on %s, not on the preferred %s: ONNX Runtime fell back", role, active[0], requested[0])


def default_concurrency(threads: int) -> int:
    """Inference calls at once: the CPUs of the process's cgroup quota and affinity, per session's threads."""
    from scenepolicy.service.limits import cpu_limit

    return max(1, cpu_limit() // max(1, threads))
