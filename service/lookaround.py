"""The policy of a gated bundle (``service.policy``): the gate on every frame, the classifier only on request.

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

from scenepolicy import gated_state as G
from scenepolicy.actions import ACTIONS, VIEW_STEP_DEG
from scenepolicy.labelling import fuse, transition, uniform
from scenepolicy.service.frames import Frame
from scenepolicy.service.policy import Choice, Labelled, Next, Policy
from scenepolicy.service.schemas import Pose
from scenepolicy.service.state import Encoded, LookPending, LookState, NodeDraft, PrevNode, SessionState


def _pose_part(pose: Pose | None, prev: PrevNode | None, run_pose: Pose | None) -> list[float]:
    if pose is None or prev is None or prev.pose is None:
        return [0.0] * len(G.POSE_PARTS)
    p, q = pose, prev.pose
    r = run_pose or q
    f = G.pose_features([np.hypot(p.x - q.x, p.y - q.y)], [G.wrap_deg(p.yaw - q.yaw)],
                        [np.hypot(p.x - r.x, p.y - r.y)], [G.wrap_deg(p.yaw - r.yaw)], [True])
    return [float(v) for v in f[0]]


class LookAroundPolicy(Policy):
    def __init__(self, runtime):
        self.rt = runtime

    def price_of(self, state: SessionState) -> tuple[float, float]:
        return tuple(state.price) if state.price else self.rt.default_price

    def arrive(self, state: SessionState, node: NodeDraft, frame: Frame, first: bool, clock) -> LookState:
        rt = self.rt
        with clock.stage("gate"):
            gf, gp = rt.gate(frame.gate)
        with clock.stage("policy"):
            prev = None if first else state.prev
            n = len(rt.labels)
            prior = uniform(n) if prev is None else transition(np.asarray(prev.belief, np.float64), rt.rule.stay_prob)
            similarity = run_similarity = 1.0
            if prev is not None:  # with the previous node's frame, and with the frame where the classifier last ran
                similarity = run_similarity = float(G.cosine(gf, prev.memory.array()))
                if prev.run_memory is not None:
                    run_similarity = float(G.cosine(gf, prev.run_memory.array()))
            return LookState(
                prior=[float(v) for v in prior], belief=[float(v) for v in prior], gate_cur=[float(v) for v in gp],
                gate_prev=[float(v) for v in (gp if prev is None else prev.gate_probs)],
                similarity=similarity, run_similarity=run_similarity,
                n_views=0, taken=[False] * len(G.ANGLE_HOPS), offset=0, first=bool(first), angles=[],
                since_run=0 if prev is None else int(prev.since_run),
                pose=_pose_part(node.pose, prev, None if prev is None else prev.run_pose),
                run_pose=None if prev is None else prev.run_pose, memory=Encoded.of(gf.astype(np.float32)))

    def decide(self, state: SessionState, look: LookState, in_hand: bool, clock) -> Choice:
        with clock.stage("policy"):
            # run_similarity None (a look stored by an older build): state_row's stand-in
            s = G.state_row(look.prior, look.belief, look.gate_cur, look.gate_prev, look.similarity, look.n_views,
                            look.taken, look.first, look.since_run, look.pose, self.price_of(state), look.run_similarity,
                            self.rt.state_parts)
            q = self.rt.lookaround_q(s)
            action = G.greedy_one(q, look.n_views, look.taken, look.first)
        qs = [float(v) for v in q]
        if action == G.ACCEPT:
            return Choice(Next.LABEL, action, qs)
        turn = (int(G.ANGLE_HOPS[action]) - look.offset) * VIEW_STEP_DEG
        if turn == 0 and look.n_views == 0 and in_hand:  # the frame in hand is the wanted view
            return Choice(Next.CLASSIFY, action, qs)
        return Choice(Next.TURN, action, qs, turn)

    def fuse(self, look: LookState, probs: np.ndarray, action: int) -> None:
        look.belief = [float(v) for v in fuse(look.belief, probs)]
        look.n_views += 1
        look.taken[action] = True
        look.offset = int(G.ANGLE_HOPS[action])
        look.angles.append(int(G.ANGLE_HOPS[action]) * VIEW_STEP_DEG)

    def wait(self, look: LookState, node: NodeDraft, choice: Choice, frame: Frame | None, sha: str, now: float):
        turn = choice.angle_deg
        pending = LookPending(node_id=node.node_id, gated=True, action=ACTIONS[choice.action], angle_deg=turn, look=look,
                              first_node=look.first, seen_at=now, q=choice.q,
                              node=node.model_copy(update=dict(decision="rotate", angle_deg=turn, inherited=False)))
        if look.first and look.n_views == 0 and frame is not None:
            pending.initial_crop = Encoded.of(frame.crop)
        return pending, {"decision": "rotate", "action": ACTIONS[choice.action], "angle_deg": turn,
                         "status": "awaiting_view", "classifier_runs": look.n_views, "q": choice.q,
                         "views_deg": list(look.angles), "first_node": look.first}

    def resume(self, pending: LookPending) -> LookState:
        return pending.look

    def abandoned(self, pending: LookPending):
        """The views seen so far label the node; a first node that has seen none is labelled from its
        initial frame (kept for this), never from the uniform prior."""
        look = pending.look
        frame = None
        if look.n_views == 0 and pending.initial_crop is not None:
            frame = Frame(self.rt, pending.initial_crop.array())
        return look, frame

    def label(self, look: LookState, node: NodeDraft, how: str) -> Labelled:
        n = look.n_views
        belief = np.asarray(look.belief)
        if how == "abandoned":
            outcome = dict(view="initial_abandoned", recognized=n > 0, classifier_runs=n, views_deg=list(look.angles))
            return Labelled(node, outcome, belief, look.memory, {})
        if n == 0:
            decision, view, angle = "inherit", "none", None
        elif look.angles == [0]:
            decision, view, angle = "recognize", "initial", 0
        else:
            decision, view, angle = "rotate", "rotated", look.angles[-1]
        outcome = dict(decision=decision, angle_deg=angle, inherited=n == 0, recognized=n > 0, view=view,
                       classifier_runs=n, views_deg=list(look.angles))
        action = ACTIONS[G.ACCEPT] if n == 0 else ACTIONS[int(np.argmax(look.taken))] if n == 1 else "accept"
        answer = {"decision": decision, "action": action, "angle_deg": angle, "status": "done", "recognized": n > 0,
                  "classifier_runs": n, "views_deg": list(look.angles), "first_node": look.first}
        return Labelled(node, outcome, belief, look.memory, answer)

    def remember(self, prev: PrevNode, look: LookState, node: NodeDraft, before: PrevNode | None) -> None:
        n = look.n_views
        prev.gate_probs, prev.pose = look.gate_cur, node.pose
        prev.since_run = 0 if n else look.since_run + 1
        prev.run_pose = node.pose if n else look.run_pose
        # the frame where the classifier last ran: this node's own (None: ``memory``), else the one inherited
        # with the label; a node labelled without any view and with nothing before it (a state stored by an
        # older build) has only its own
        prev.run_memory = None if n or before is None else (before.run_memory or before.memory)
