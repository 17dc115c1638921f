"""The timed replay that gives ``mct``: sampled nodes replayed with the real models, every method
in turn at the same node, so that whatever the machine does meanwhile falls on all of them alike.

``NodeReplay(nodes, classifier, policy, rule)`` is one method's replay of its own walk's results
at the sampled positions: exactly what the method computed there.

- A gated policy: the gate on the arrival frame (read at the gate's own, smaller size), per
  decision the state, the policy head and the masked choice as the service makes them, then
  the classifier on each view it classified.
- Another policy: the backbone on the initial view (the classifier's, or the policy's own) and the
  policy on it, with the cached previous features (the same-sized array stands in); a two-input
  policy runs on the previous (cached) and the current image.
- Every classified view runs backbone + classifier head, except that a view whose features were
  computed already only runs the head; then the label update. Nodes that classify more than two
  views (the oracles' 12, chosen up front) run batched.

``time_interleaved(replays)`` times them node by node: at each sampled position every method's
node is decoded (timed apart: JPEG decode, resize, normalise) and then computed ``repeats`` times,
the methods taking turns in an order that rotates with the position and the repeat; a node's
median counts (other jobs on a shared CPU otherwise add outliers; a node of more than two views,
once). Timing the methods one after another instead lets the machine's speed drift between them:
two identical methods then differed by up to a seventh.
"""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np

from scenepolicy.data.homes import Home
from scenepolicy.data.metrics import NodeResult, Timing
from scenepolicy.gated_state import ANGLE_HOPS, greedy_one, placeholder_state
from scenepolicy.labelling import LabellingRule, next_belief
from scenepolicy.preprocess import read_array

PARTS = ("gate", "backbone", "classifier_head", "policy", "labelling")
_NOTHING_TAKEN = [False] * len(ANGLE_HOPS)


class NodeReplay:
    """One method's sampled nodes and the models that computed them."""

    def __init__(self, nodes: Sequence[tuple[Home, NodeResult]], classifier, policy=None,
                 rule: LabellingRule = LabellingRule("overwrite")):
        if not nodes:
            raise ValueError("no nodes to time")
        self.nodes, self.classifier, self.policy, self.rule = list(nodes), classifier, policy, rule
        self.gated = getattr(policy, "policy_kind", None) == "gated"
        self.n_labels = len(classifier.labels)
        self.compute = np.zeros(len(self.nodes))
        self.decode = np.zeros(len(self.nodes))
        self.parts = dict.fromkeys(PARTS, 0.0)

    def images(self, j: int) -> dict:
        home, r = self.nodes[j]
        spec = self.classifier.input_spec
        needed = list(dict.fromkeys(([r.initial] if r.policy_runs and not self.gated else []) + list(r.classified)))
        images = {v: read_array(home.image_path(v), spec) for v in needed}
        if self.gated and r.policy_runs:  # the gate reads the arrival frame at its own, smaller size
            images["gate"] = read_array(home.image_path(r.initial), self.policy.gate.spec)
        return images

    def repeats(self, j: int, repeats: int) -> int:
        return 1 if len(self.nodes[j][1].classified) > 2 else max(1, repeats)  # long batched nodes: one run is steady enough

    def compute_once(self, j: int, images: dict) -> tuple[float, dict]:
        r = self.nodes[j][1]
        classifier, policy, rule = self.classifier, self.policy, self.rule
        local = dict.fromkeys(PARTS, 0.0)
        feats = {}
        c0 = time.perf_counter()
        if r.policy_runs and self.gated:  # gate on the arrival frame, then one policy head call per decision
            a = time.perf_counter()
            g = policy.gate.features(images["gate"][None])
            gp = policy.gate.probs(g)[0]
            local["gate"] += time.perf_counter() - a
            a = time.perf_counter()
            for _ in range(r.policy_runs):  # state, head and masked choice, as the service decides
                greedy_one(policy.q(placeholder_state(gp, parts=policy.parts))[0], 0, _NOTHING_TAKEN, True)
            local["policy"] += time.perf_counter() - a
        elif r.policy_runs and policy is not None:
            x = images[r.initial][None]
            pp = np.full((1, self.n_labels), 1.0 / self.n_labels, np.float32)
            if policy.policy_kind == "two_input":
                a = time.perf_counter()
                policy.q_images(x, x, pp)
                local["policy"] += time.perf_counter() - a
            else:
                a = time.perf_counter()
                f = classifier.backbone(x)
                feats[r.initial] = f
                pf = policy.backbone(x) if policy.has_backbone else f
                local["backbone"] += time.perf_counter() - a
                a = time.perf_counter()
                policy.q(pf, pf, pp)
                local["policy"] += time.perf_counter() - a
        belief = None
        todo = [v for v in r.classified if v not in feats]
        if len(todo) > 2:  # views chosen up front (the oracles' 12): one batched backbone + head call
            a = time.perf_counter()
            fs = classifier.backbone(np.stack([images[v] for v in todo]))
            b = time.perf_counter()
            ps = classifier.head(fs)
            c = time.perf_counter()
            for p in ps:
                belief = next_belief(rule, belief, p)
            local["backbone"] += b - a
            local["classifier_head"] += c - b
            local["labelling"] += time.perf_counter() - c
            return time.perf_counter() - c0, local
        for v in r.classified:
            a = time.perf_counter()
            f = feats.get(v)
            if f is None:
                f = classifier.backbone(images[v][None])
                feats[v] = f
            b = time.perf_counter()
            p = classifier.head(f)[0]
            c = time.perf_counter()
            belief = next_belief(rule, belief, p)
            d = time.perf_counter()
            local["backbone"] += b - a
            local["classifier_head"] += c - b
            local["labelling"] += d - c
        if not r.classified:
            a = time.perf_counter()
            next_belief(rule, np.full(self.n_labels, 1.0 / self.n_labels), None)
            local["labelling"] += time.perf_counter() - a
        return time.perf_counter() - c0, local

    def record(self, j: int, runs: list[tuple[float, dict]]) -> None:
        compute, local = sorted(runs, key=lambda x: x[0])[len(runs) // 2]
        self.compute[j] = compute
        for k in PARTS:
            self.parts[k] += local[k]

    def timing(self) -> Timing:
        n = len(self.nodes)
        return Timing(
            ms_per_node=1000.0 * float(self.compute.sum()) / n,
            decode_ms_per_node=1000.0 * float(self.decode.sum()) / n,
            backend=getattr(self.classifier, "backend", "unknown"),
            threads=int(self.classifier.threads),
            nodes_timed=n,
            parts_ms={k: 1000.0 * v / n for k, v in self.parts.items()},
        )


def time_interleaved(replays: Sequence[NodeReplay], repeats: int = 3, warmup: int = 2, progress=None) -> list[Timing]:
    """Time every replay node by node, the methods in turn (see the module docstring); one
    ``Timing`` per replay, in order. All replays must hold the same number of nodes."""
    if not replays:
        return []
    n = len(replays[0].nodes)
    if any(len(r.nodes) != n for r in replays):
        raise ValueError("every method must replay the same sampled positions")
    k = len(replays)
    for j in range(min(warmup, n)):  # first calls of a session allocate: not counted
        for rp in replays:
            rp.compute_once(j, rp.images(j))
    for j in range(n):
        images = []
        for rp in replays:
            t0 = time.perf_counter()
            images.append(rp.images(j))
            rp.decode[j] = time.perf_counter() - t0
        runs: list[list] = [[] for _ in replays]
        for rep in range(max(1, repeats)):
            for s in range(k):
                i = (s + j + rep) % k
                if len(runs[i]) < replays[i].repeats(j, repeats):
                    runs[i].append(replays[i].compute_once(j, images[i]))
        for rp, got in zip(replays, runs):
            rp.record(j, got)
        if progress is not None:
            progress.update(1)
    return [rp.timing() for rp in replays]
