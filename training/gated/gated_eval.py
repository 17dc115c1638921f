"""The gated look-around policy in ``scenepolicy eval``: its walks on the test paths, its
frontier over prices, and the runners the timed replay uses.

A ``GatedPolicy`` is either a bundle's ONNX graphs (gate + look-around head) or a torch
checkpoint of ``scenepolicy train gated`` next to a bundle's gate. Its walks use the same
seeded paths and the same classifier probabilities as every other method; each node's record
lists the views it classified, so runs, accuracy and the timed replay count exactly what the
service runs: the gate on every arrival frame, the policy head once per decision, the
classifier backbone and head on each classified view.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scenepolicy import gated_state as G
from scenepolicy.errors import UserError
from scenepolicy.training.gated.lookaround_env import HomeArrays, PathSet, walk_all
from scenepolicy.data.metrics import NodeResult


class BundleGate:
    """The bundle's gate graphs (features and scene probabilities of a frame)."""

    def __init__(self, bundle, threads: int = 1):
        from scenepolicy.training.gated.gate_runner import GateRunner

        self.runner = GateRunner(bundle.graph_path("gate_backbone"), bundle.graph_path("gate_head"), bundle.gate_spec, threads)
        self.spec = bundle.gate_spec
        self.cache_tag = self.runner.cache_tag

    def features(self, images: np.ndarray) -> np.ndarray:
        return self.runner.features(images)

    def probs(self, features: np.ndarray) -> np.ndarray:
        return self.runner.probs(features)


class GatedPolicy:
    policy_kind = "gated"
    has_backbone = False
    uses_prev_probs = False

    def __init__(self, name: str, q_fn, gate: BundleGate, stay_prob: float, default_price: tuple[float, float], state_dim: int,
                 parts: tuple[str, ...]):
        self.name = name
        self.parts = parts  # the state layout the policy was trained on
        self.q_fn = q_fn
        self.gate = gate
        self.stay_prob = stay_prob
        self.default_price = default_price
        self.state_dim = state_dim

    def q(self, states: np.ndarray) -> np.ndarray:
        return self.q_fn(np.asarray(states, np.float32))

    @classmethod
    def from_bundle(cls, bundle, threads: int = 1) -> "GatedPolicy":
        from scenepolicy.training.onnx_models import ort_session

        sess = ort_session(bundle.graph_path("lookaround_head"), threads)
        fn = lambda s: sess.run(None, {"state": np.ascontiguousarray(s, np.float32)})[0]  # noqa: E731
        return cls(f"{bundle.name} {bundle.version} (bundle)", fn, BundleGate(bundle, threads), bundle.labelling.stay_prob,
                   bundle.default_price, bundle.state_dim, bundle.state_parts)

    @classmethod
    def from_checkpoint(cls, path: str, bundle, threads: int = 1) -> "GatedPolicy":
        """A training checkpoint, run as a bundle runs it: its head exported to ONNX (kept for
        the policy's lifetime) on ONNX Runtime, so the walk and the timed replay do exactly the
        service's work and not torch's per-call overhead."""
        import tempfile

        from scenepolicy.training.onnx_graphs import export_lookaround_head
        from scenepolicy.training.onnx_models import ort_session
        from scenepolicy.training.gated.train_gated import load_gated_policy

        if bundle is None or bundle.policy_kind != "gated":
            raise UserError(f"{path}: a gated policy checkpoint is evaluated next to a gated bundle's gate: pass --bundle DIR "
                            "of a bundle with a gate (scenepolicy export gated)")
        net, ck = load_gated_policy(path)
        parts = G.known_layout(ck["state_layout"], len(ck["labels"]))
        if parts is None:
            raise UserError(f"{path}: its state layout {ck['state_layout']} is not one this build assembles: retrain it")
        work = tempfile.TemporaryDirectory(prefix="scenepolicy-gated-")
        head = Path(work.name) / "lookaround_head.onnx"
        export_lookaround_head(net, int(ck["state_dim"]), head)
        sess = ort_session(head, threads)
        fn = lambda s: sess.run(None, {"state": np.ascontiguousarray(s, np.float32)})[0]  # noqa: E731
        # each seed at its own default price (picked on the validation homes by the rule that picked the
        # bundle's, since seeds differ in how many runs a price buys); older checkpoints: the bundle's
        price = tuple(float(v) for v in ck["default_price"]) if ck.get("default_price") else bundle.default_price
        policy = cls(str(path), fn, BundleGate(bundle, threads), float(ck["config"]["stay_prob"]), price,
                     int(ck["state_dim"]), parts)
        policy._workdir = work  # the exported graph lives as long as the policy
        return policy


def is_gated_checkpoint(path: str) -> bool:
    import torch

    try:
        ck = torch.load(path, map_location="cpu", weights_only=False)
    except Exception:  # noqa: BLE001 - not ours to judge here; the policy loader says what is wrong
        return False
    return isinstance(ck, dict) and ck.get("kind") == "gated_policy"


def home_arrays(homes, arrays, gate: BundleGate, truths, cache: Path) -> list[HomeArrays]:
    from scenepolicy.training.gated.gate_runner import home_gate_features

    out = []
    for h, a, tr in zip(homes, arrays, truths):
        gf = np.nan_to_num(home_gate_features(h, gate.runner, cache))
        out.append(HomeArrays(h, np.nan_to_num(a.probs, nan=1.0 / a.probs.shape[1]), gate.probs(gf), gf, tr))
    return out


def walk_results(policy: GatedPolicy, path_set: PathSet, paths, price, pose: bool) -> list[list[list[NodeResult]]]:
    """Records per home, per path, per node (the structure every other method returns)."""
    walkers, _ = walk_all(path_set, policy.q, price, pose, policy.stay_prob, record=True, parts=policy.parts)
    flat = [nodes for w in walkers for nodes in w.nodes]
    res, j = [], 0
    for ps in paths:
        per_home = []
        for _ in ps:
            per_home.append([NodeResult(point=n["point"], initial=(n["point"], n["view"]), action=None, classified=n["classified"],
                                        label=n["label"], score=n["score"], correct=n["label"] == n["truth"],
                                        inherited=n["inherited"], policy_runs=len(n["classified"]) + 1)
                             for n in flat[j]])
            j += 1
        res.append(per_home)
    return res
