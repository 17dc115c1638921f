"""The node step of a gated bundle: the gate on every frame, the classifier only on request.

A new node's frame goes through the gate (small encoder: features + scene probabilities). The
look-around policy (``scenepolicy.gated_state``) then decides, as often as it likes up to
``MAX_VIEWS`` views per node: ``inherit`` (no classifier run), classify the frame in hand
(``rotate_0`` before any turn), turn (``awaiting_view`` with ``angle_deg`` relative to the
robot's *current* heading, the rotated view comes back on ``/v1/node/{id}/view``), or accept the
belief after the views seen so far. Nothing but features and beliefs is kept: the previous
node's gate features and scene probabilities, its belief, its pose and what was classified since.

The price of a classifier run and of a 30-degree turn conditions the policy: the robot's session
setting (sticky, from any node request that gives ``price``/``turn_price``) or the bundle's default.
"""

from __future__ import annotations

import numpy as np
from PIL import Image

from scenepolicy import gated_state as G
from scenepolicy.actions import ACTIONS, ROTATE_0
from scenepolicy.labelling import fuse, transition, uniform
from scenepolicy.service.schemas import Pose
from scenepolicy.service.state import Encoded, LookPending, LookState, NodeDraft, NodeRecord, PrevNode, SessionState

VIEW_STEP = 30


def _pose_part(pose: Pose | None, prev: PrevNode | None, run_pose: Pose | None) -> list[float]:
    if pose is None or prev is None or prev.pose is None:
        return [0.0] * len(G.POSE_PARTS)
    p, q = pose, prev.pose
    r = run_pose or q
    f = G.pose_features([np.hypot(p.x - q.x, p.y - q.y)], [G.wrap_deg(p.yaw - q.yaw)],
                        [np.hypot(p.x - r.x, p.y - r.y)], [G.wrap_deg(p.yaw - r.yaw)], [True])
    return [float(v) for v in f[0]]


class LookAroundSteps:
    """``start`` / ``view`` for gated bundles; uses the Engine's map bookkeeping."""

    def __init__(self, engine):
        self.engine = engine
        self.rt = engine.rt

    def price_of(self, state: SessionState) -> tuple[float, float]:
        return tuple(state.price) if state.price else self.rt.default_price

    def _q(self, look: LookState, price) -> tuple[int, list[float]]:
        # run_similarity None (a look stored by an older build): state_row's stand-in
        s = G.state_row(look.prior, look.belief, look.gate_cur, look.gate_prev, look.similarity, look.n_views, look.taken,
                        look.first, look.since_run, look.pose, price, look.run_similarity, self.rt.state_parts)
        q = self.rt.lookaround_q(s)
        return G.greedy_one(q, look.n_views, look.taken, look.first), [float(v) for v in q]

    def _classify(self, look: LookState, img, action: int, clock) -> None:
        rt = self.rt
        with clock.stage("classifier"):
            probs = rt.classify(rt.features(rt.normalise(rt.crop(img))))
            look.belief = [float(v) for v in fuse(look.belief, probs)]
            look.n_views += 1
            look.taken[action] = True
            look.offset = int(G.ANGLE_HOPS[action])
            look.angles.append(int(G.ANGLE_HOPS[action]) * VIEW_STEP)

    def _advance(self, state: SessionState, node: NodeDraft, look: LookState, img, price, now: float, events: list[str],
                 clock) -> dict:
        """Decide until the node is done or a turn is needed; returns the answer's fields."""
        while True:
            with clock.stage("policy"):
                action, q = self._q(look, price)
            if action == G.ACCEPT:
                return self._accept(state, node, look, now, q)
            turn = (int(G.ANGLE_HOPS[action]) - look.offset) * VIEW_STEP
            if turn == 0 and look.n_views == 0 and img is not None:  # the frame in hand is the wanted view
                self._classify(look, img, action, clock)
                events.append("classifier_run")
                continue
            state.pending = LookPending(node_id=node.node_id, gated=True, action=ACTIONS[action], angle_deg=turn, look=look,
                                        first_node=look.first, seen_at=now, q=q,
                                        node=node.model_copy(update=dict(decision="rotate", angle_deg=turn, inherited=False)))
            if look.first and look.n_views == 0 and img is not None:
                state.pending.initial_crop = Encoded.of(self.rt.crop(img))
            return {"decision": "rotate", "action": ACTIONS[action], "angle_deg": turn, "status": "awaiting_view",
                    "classifier_runs": look.n_views, "q": q, "views_deg": list(look.angles)}

    def finish(self, state: SessionState, node: NodeDraft, look: LookState, now: float, **outcome) -> NodeRecord:
        """Label the node from the belief after its views and keep what the next node's state needs."""
        n = look.n_views
        before = state.prev  # an inherited node ends in its own request: this is still the node it inherits from
        done = self.engine._finish(state, node, look.memory, np.asarray(look.belief), now, **outcome)
        prev = state.prev
        prev.gate_probs, prev.pose = look.gate_cur, node.pose
        prev.since_run = 0 if n else look.since_run + 1
        prev.run_pose = node.pose if n else look.run_pose
        # the frame where the classifier last ran: this node's own (None: ``memory``), else the one inherited
        # with the label; a node labelled without any view and with nothing before it (a state stored by an
        # older build) has only its own
        prev.run_memory = None if n or before is None else (before.run_memory or before.memory)
        return done

    def abandon(self, state: SessionState, pending: LookPending, now: float, clock) -> NodeRecord:
        """Label a pending node from the views seen so far; a first node that has seen none is labelled
        from its initial frame (kept for this), never from the uniform prior."""
        look = pending.look
        if look.n_views == 0 and pending.initial_crop is not None:
            self._classify(look, Image.fromarray(pending.initial_crop.array(), "RGB"), ROTATE_0, clock)
        n = look.n_views
        return self.finish(state, pending.node, look, now, view="initial_abandoned", recognized=n > 0, classifier_runs=n,
                           views_deg=list(look.angles))

    def _accept(self, state: SessionState, node: NodeDraft, look: LookState, now: float, q) -> dict:
        n = look.n_views
        if n == 0:
            decision, view, angle = "inherit", "none", None
        elif look.angles == [0]:
            decision, view, angle = "recognize", "initial", 0
        else:
            decision, view, angle = "rotate", "rotated", look.angles[-1]
        done = self.finish(state, node, look, now, decision=decision, angle_deg=angle, inherited=n == 0, recognized=n > 0,
                           view=view, classifier_runs=n, views_deg=list(look.angles))
        state.pending = None
        return {"decision": decision, "action": ACTIONS[G.ACCEPT] if n == 0 else ACTIONS[int(np.argmax(look.taken))] if n == 1 else "accept",
                "angle_deg": angle, "status": "done", "label": done.label, "score": done.score, "recognized": n > 0,
                "probs": done.probs, "classifier_runs": n, "q": q, "views_deg": list(look.angles)}

    # ---- the two requests --------------------------------------------------------------------------
    def start(self, state: SessionState, node: NodeDraft, img, first: bool, now: float, events: list[str], clock) -> dict:
        """A new node's frame (``node`` built by the Engine). Returns the answer's fields."""
        rt = self.rt
        with clock.stage("gate"):
            gf, gp = rt.gate(img)
        with clock.stage("policy"):
            prev = None if first else state.prev
            n = len(rt.labels)
            prior = uniform(n) if prev is None else transition(np.asarray(prev.belief, np.float64), rt.rule.stay_prob)
            similarity = run_similarity = 1.0
            if prev is not None:  # with the previous node's frame, and with the frame where the classifier last ran
                similarity = run_similarity = float(G.cosine(gf, prev.memory.array()))
                if prev.run_memory is not None:
                    run_similarity = float(G.cosine(gf, prev.run_memory.array()))
            look = LookState(
                prior=[float(v) for v in prior], belief=[float(v) for v in prior], gate_cur=[float(v) for v in gp],
                gate_prev=[float(v) for v in (gp if prev is None else prev.gate_probs)],
                similarity=similarity, run_similarity=run_similarity,
                n_views=0, taken=[False] * len(G.ANGLE_HOPS), offset=0, first=bool(first), angles=[],
                since_run=0 if prev is None else int(prev.since_run),
                pose=_pose_part(node.pose, prev, None if prev is None else prev.run_pose),
                run_pose=None if prev is None else prev.run_pose, memory=Encoded.of(gf.astype(np.float32)))
        return self._advance(state, node, look, img, self.price_of(state), now, events, clock)

    def view(self, state: SessionState, img, now: float, events: list[str], clock) -> dict:
        p = state.pending
        look = p.look
        self._classify(look, img, ACTIONS.index(p.action), clock)
        events.append("classifier_run")
        return self._advance(state, p.node, look, None, self.price_of(state), now, events, clock)
