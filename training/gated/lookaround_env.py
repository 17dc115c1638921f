"""Walking paths with the gated policy, many at once, on cached per-view arrays.

``PathSet`` packs seeded paths of several homes into padded arrays: for every node the arrival
view's row in the classifier's probabilities, the gate's scene probabilities of the arrival
frame, the row of its unit-length gate embedding (the state's similarities to the previous
node's and to the last classified node's frame are dot products of these rows), the truth, and the
pose (position and heading of the arrival view). ``LookAround`` holds one walker per path and
applies one decision per walker (``step``), exactly as ``scenepolicy.gated_state`` and the
service define it; ``clone`` lets training score all six actions of a state (the outcome of
every action is known offline). The walk records what evaluation needs per node (label,
classified views, inheritance).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scenepolicy import gated_state as G
from scenepolicy.labelling import fuse, transition
from scenepolicy.data.homes import VIEWS_PER_POINT, Home


@dataclass
class HomeArrays:
    """What the walk reads of one home: classifier probs and gate features of every view."""
    home: Home
    probs: np.ndarray  # [n_points * 12, C]
    gate_probs: np.ndarray  # [n_points * 12, C]
    gate_features: np.ndarray  # [n_points * 12, D]
    truth: np.ndarray  # [n_points]


def _heading(home: Home, p: int, k: int) -> float:
    hd = home.points[p].headings_deg
    return float(hd[k]) if hd else 30.0 * k


@dataclass
class PathSet:
    probs: np.ndarray  # [R, C] all homes' views stacked
    base: np.ndarray  # [P, L] row of the arrival point's view 0
    view: np.ndarray  # [P, L] arrival view index
    truth: np.ndarray  # [P, L]
    gate_p: np.ndarray  # [P, L, C]
    pos: np.ndarray  # [P, L, 2]
    heading: np.ndarray  # [P, L] degrees
    length: np.ndarray  # [P]
    home_of: np.ndarray  # [P] index into homes
    gate_unit: np.ndarray  # [R, D] unit-length gate features of every view, homes stacked
    gate_row: np.ndarray  # [P, L] row of the arrival view in gate_unit
    paths: list = field(default_factory=list)  # the (point, view) lists, for records

    @property
    def n_labels(self) -> int:
        return self.probs.shape[1]

    @classmethod
    def build(cls, homes: list[HomeArrays], paths_by_home: list[list]) -> "PathSet":
        probs, offsets, off = [], [], 0
        for h in homes:
            probs.append(h.probs)
            offsets.append(off)
            off += h.probs.shape[0]
        flat = [(i, p) for i, ps in enumerate(paths_by_home) for p in ps]
        P, L = len(flat), max(len(p) for _, p in flat)
        C = homes[0].probs.shape[1]
        base = np.zeros((P, L), np.int64)
        view = np.zeros((P, L), np.int64)
        truth = np.zeros((P, L), np.int64)
        gate_p = np.zeros((P, L, C), np.float32)
        pos = np.zeros((P, L, 2), np.float32)
        heading = np.zeros((P, L), np.float32)
        length = np.zeros(P, np.int64)
        home_of = np.zeros(P, np.int64)
        gate_row = np.zeros((P, L), np.int64)
        unit = [h.gate_features / (np.linalg.norm(h.gate_features, axis=1, keepdims=True) + 1e-8) for h in homes]
        for j, (i, path) in enumerate(flat):
            h = homes[i]
            rows = np.array([h.home.flat_index((int(p), int(k))) for p, k in path])
            pts = np.array([int(p) for p, _ in path])
            n = len(path)
            length[j], home_of[j] = n, i
            base[j, :n] = offsets[i] + pts * VIEWS_PER_POINT
            view[j, :n] = [int(k) for _, k in path]
            truth[j, :n] = h.truth[pts]
            gate_p[j, :n] = h.gate_probs[rows]
            gate_row[j, :n] = offsets[i] + rows
            pos[j, :n] = [h.home.points[p].position for p in pts]
            heading[j, :n] = [_heading(h.home, int(p), int(k)) for p, k in path]
        return cls(np.concatenate(probs).astype(np.float64), base, view, truth, gate_p, pos, heading, length,
                   home_of, np.concatenate(unit).astype(np.float32), gate_row, [p for _, p in flat])


class LookAround:
    """One walker per path of ``paths`` (indices ``pids``), all stepping together."""

    def __init__(self, paths: PathSet, pids: np.ndarray, price: np.ndarray, pose_present: np.ndarray, stay_prob: float,
                 record: bool = False, parts=G.LAYOUT_PARTS):
        self.ps = paths
        self.stay = stay_prob
        B, C = len(pids), paths.n_labels
        self.pid = np.asarray(pids, np.int64)
        self.t = np.zeros(B, np.int64)
        self.n_views = np.zeros(B, np.int64)
        self.taken = np.zeros((B, len(G.ANGLE_HOPS)), bool)
        self.offset = np.zeros(B, np.int64)
        self.prior = np.full((B, C), 1.0 / C)
        self.belief = self.prior.copy()
        self.since_run = np.zeros(B, np.int64)
        self.run_pos = paths.pos[self.pid, 0].copy()
        self.run_head = paths.heading[self.pid, 0].copy()
        self.run_row = paths.gate_row[self.pid, 0].copy()  # arrival view of the last node that ran the classifier
        self.parts = tuple(parts)
        self.price = np.asarray(price, np.float32).reshape(B, 2)
        self.present = np.asarray(pose_present, bool).reshape(B)
        self.done = np.zeros(B, bool)
        self.record = record
        self.nodes: list[list[dict]] = [[] for _ in range(B)] if record else []
        self._views: list[list] = [[] for _ in range(B)] if record else []

    def clone(self) -> "LookAround":
        c = object.__new__(LookAround)
        for k, v in self.__dict__.items():
            setattr(c, k, v.copy() if isinstance(v, np.ndarray) else v)
        c.record = False
        return c

    # --- what the policy sees -------------------------------------------------------------
    def state(self) -> np.ndarray:
        ps, t = self.ps, np.minimum(self.t, self.ps.length[self.pid] - 1)
        prev = np.maximum(t - 1, 0)
        pos, prev_pos = ps.pos[self.pid, t], ps.pos[self.pid, prev]
        head, prev_head = ps.heading[self.pid, t], ps.heading[self.pid, prev]
        pose = G.pose_features(np.linalg.norm(pos - prev_pos, axis=1), G.wrap_deg(head - prev_head),
                               np.linalg.norm(pos - self.run_pos, axis=1), G.wrap_deg(head - self.run_head), self.present)
        cur = ps.gate_unit[ps.gate_row[self.pid, t]]
        prev_sim = np.where(t == 0, 1.0, (cur * ps.gate_unit[ps.gate_row[self.pid, prev]]).sum(1))  # with the previous node
        run_sim = (cur * ps.gate_unit[self.run_row]).sum(1)  # with the last node that ran the classifier
        return G.state_vector(self.prior, self.belief, ps.gate_p[self.pid, t], ps.gate_p[self.pid, prev], prev_sim,
                              self.n_views, self.taken, t == 0, self.since_run, pose, self.price, run_sim, self.parts)

    def mask(self) -> np.ndarray:
        m = G.action_mask(self.n_views, self.taken, self.t == 0)
        m[self.done] = False
        m[self.done, G.ACCEPT] = True
        return m

    # --- one decision per walker ----------------------------------------------------------
    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply ``actions``; returns (reward, node_ended). Finished walkers get 0 and stay done."""
        a = np.asarray(actions, np.int64)
        live = ~self.done
        reward = np.zeros(len(a))
        ended = np.zeros(len(a), bool)
        ps = self.ps
        rot = live & (a != G.ACCEPT)
        if rot.any():
            i = np.nonzero(rot)[0]
            hops = G.ANGLE_HOPS[a[i]]
            t = self.t[i]
            row = ps.base[self.pid[i], t] + (ps.view[self.pid[i], t] + hops) % VIEWS_PER_POINT
            self.belief[i] = fuse(self.belief[i], ps.probs[row])
            reward[i] -= self.price[i, 0] + self.price[i, 1] * np.abs(hops - self.offset[i])
            self.offset[i] = hops
            self.taken[i, a[i]] = True
            self.n_views[i] += 1
            if self.record:
                for j, h in zip(i, hops):
                    p, k = self.ps.paths[self.pid[j]][self.t[j]]
                    self._views[j].append((int(p), int((int(k) + int(h)) % VIEWS_PER_POINT)))
        acc = live & (a == G.ACCEPT)
        if acc.any():
            i = np.nonzero(acc)[0]
            t = self.t[i]
            label = self.belief[i].argmax(1)
            truth = ps.truth[self.pid[i], t]
            reward[i] += (label == truth)
            ended[i] = True
            ran = self.n_views[i] > 0
            if self.record:
                for j, lab, tr, r in zip(i, label, truth, ran):
                    p, k = self.ps.paths[self.pid[j]][self.t[j]]
                    self.nodes[j].append({"point": int(p), "view": int(k), "label": int(lab), "truth": int(tr),
                                          "score": float(self.belief[j].max()), "classified": tuple(self._views[j]),
                                          "inherited": not r})
                    self._views[j] = []
            self.since_run[i] = np.where(ran, 0, self.since_run[i] + 1)
            self.run_pos[i] = np.where(ran[:, None], ps.pos[self.pid[i], t], self.run_pos[i])
            self.run_head[i] = np.where(ran, ps.heading[self.pid[i], t], self.run_head[i])
            self.run_row[i] = np.where(ran, ps.gate_row[self.pid[i], t], self.run_row[i])
            self.t[i] += 1
            self.done[i] = self.t[i] >= ps.length[self.pid[i]]
            self.prior[i] = transition(self.belief[i], self.stay)
            self.belief[i] = self.prior[i]
            self.n_views[i] = 0
            self.taken[i] = False
            self.offset[i] = 0
        return reward, ended


def walk_all(paths: PathSet, q_fn, price, pose_present: bool, stay_prob: float, record: bool = False, chunk: int = 4096,
             parts=G.LAYOUT_PARTS):
    """Greedy walk of every path with ``q_fn(states) -> q`` (states of layout ``parts``); returns (walkers, decisions)."""
    walkers, decisions = [], 0
    for s in range(0, len(paths.length), chunk):
        pids = np.arange(s, min(s + chunk, len(paths.length)))
        env = LookAround(paths, pids, np.tile(np.asarray(price, np.float32), (len(pids), 1)),
                         np.full(len(pids), pose_present), stay_prob, record=record, parts=parts)
        while not env.done.all():
            q = q_fn(env.state())
            a = G.masked_greedy(q, env.mask())
            decisions += int((~env.done).sum())
            env.step(a)
        walkers.append(env)
    return walkers, decisions


def walk_metrics(walkers) -> dict:
    """Node-level figures of recorded walks (pooled over paths)."""
    nodes = [n for w in walkers for per in w.nodes for n in per]
    correct = sum(n["label"] == n["truth"] for n in nodes)
    runs = sum(len(n["classified"]) for n in nodes)
    inh = [n for n in nodes if n["inherited"]]
    return {"nodes": len(nodes), "acc": correct / max(1, len(nodes)), "runs_per_node": runs / max(1, len(nodes)),
            "re": runs / correct if correct else float("inf"), "inherit_rate": len(inh) / max(1, len(nodes)),
            "inherit_precision": (sum(n["label"] == n["truth"] for n in inh) / len(inh)) if inh else None}
