"""The policy of the older bundle kinds (``shared_backbone``, ``two_input``): the paper's DQN, one
greedy action over q per node. ``inherit`` labels the node from the previous node's belief,
``rotate_0`` classifies the frame in hand, another rotation waits for the rotated view and
classifies it. The memory for the next node is this node's initial view: its policy features
(shared backbone) or its classifier crop (two-input policy)."""

from __future__ import annotations

from dataclasses import dataclass
import numpy as np

from scenepolicy.actions import ACTIONS, ANGLES, INHERIT, ROTATE_0
from scenepolicy.labelling import masked_argmax, next_belief, uniform
from scenepolicy.service.frames import Frame
from scenepolicy.service.policy import Choice, Labelled, Next, Policy
from scenepolicy.service.state import Encoded, NodeDraft, PendingView, SessionState


@dataclass
class DqnLook:
    action: int
    q: list[float]
    first: bool
    prev_belief: np.ndarray | None  # the previous node's belief, None on a path's first node
    memory: Encoded
    keep_crop: bool = False  # the classifier cannot reuse ``memory``: a pending node keeps its crop
    belief: np.ndarray | None = None  # after the classified view


class DqnPolicy(Policy):
    def __init__(self, runtime):
        self.rt = runtime

    def arrive(self, state: SessionState, node: NodeDraft, frame: Frame, first: bool, clock) -> DqnLook:
        rt = self.rt
        with clock.stage("decode"):
            x = frame.tensor()
        with clock.stage("policy"):
            prev_belief = None if first else np.asarray(state.prev.belief, np.float64)
            prev_probs = uniform(len(rt.labels)) if first else prev_belief
            shared = rt.kind == "shared_backbone" and not rt.separate_policy_backbone
            if rt.kind == "shared_backbone":
                cur = rt.policy_features(x, frame.features() if shared else None)
                prev = cur if first else state.prev.memory.array()
                memory = Encoded.of(cur)
                q = rt.q_values(prev, cur, prev_probs)
            else:
                prev = x if first else rt.normalise(state.prev.memory.array())
                memory = Encoded.of(frame.crop)
                q = rt.q_values(prev, x, prev_probs)
            action = masked_argmax(q, first_node=first)
        return DqnLook(action=action, q=[float(v) for v in q], first=first, prev_belief=prev_belief, memory=memory,
                       keep_crop=not shared)

    def decide(self, state: SessionState, look: DqnLook, in_hand: bool, clock) -> Choice:
        if look.belief is not None or look.action == INHERIT:
            return Choice(Next.LABEL, look.action, look.q)
        if look.action == ROTATE_0 and in_hand:
            return Choice(Next.CLASSIFY, look.action, look.q)
        return Choice(Next.TURN, look.action, look.q, ANGLES[look.action])

    def fuse(self, look: DqnLook, probs: np.ndarray, action: int) -> None:
        look.belief = next_belief(self.rt.rule, look.prev_belief, probs)

    def wait(self, look: DqnLook, node: NodeDraft, choice: Choice, frame: Frame, sha: str, now: float):
        angle = choice.angle_deg
        pending = PendingView(node_id=node.node_id, action=ACTIONS[look.action], angle_deg=angle, memory=look.memory,
                              prev_belief=None if look.prev_belief is None else [float(v) for v in look.prev_belief],
                              first_node=look.first, seen_at=now, initial_sha=sha, q=look.q,
                              node=node.model_copy(update=dict(decision="rotate", angle_deg=angle, inherited=False)))
        if look.keep_crop:  # two-input policy or a separate policy backbone: keep the image
            pending.crop = Encoded.of(frame.crop)
        return pending, dict(decision="rotate", angle_deg=angle, status="awaiting_view", action=ACTIONS[look.action],
                             first_node=look.first, q=look.q)

    def resume(self, pending: PendingView) -> DqnLook:
        return DqnLook(action=ACTIONS.index(pending.action), q=list(pending.q), first=pending.first_node,
                       prev_belief=None if pending.prev_belief is None else np.asarray(pending.prev_belief),
                       memory=pending.memory)

    def abandoned(self, pending: PendingView):
        if pending.crop is None:  # shared backbone: the node's memory is the backbone's features
            frame = Frame(self.rt, None, features=pending.memory.array())
        else:
            frame = Frame(self.rt, pending.crop.array())
        return self.resume(pending), frame

    def label(self, look: DqnLook, node: NodeDraft, how: str) -> Labelled:
        if how == "arrival" and look.belief is None:  # inherit
            node = node.model_copy(update=dict(decision="inherit", angle_deg=None, inherited=True))
            belief = next_belief(self.rt.rule, look.prev_belief, None)
            outcome = dict(recognized=False, view="none", classifier_runs=0)
        elif how == "arrival":  # rotate_0: the frame in hand classified
            node = node.model_copy(update=dict(decision="recognize", angle_deg=0, inherited=False))
            belief, outcome = look.belief, dict(recognized=True, view="initial", classifier_runs=1)
        else:  # the rotated view, or an abandoned node's initial view
            belief = look.belief
            outcome = dict(recognized=True, view="rotated" if how == "view" else "initial_abandoned", classifier_runs=1)
        answer = dict(decision=node.decision, action=ACTIONS[look.action], angle_deg=node.angle_deg, status="done",
                      recognized=outcome["recognized"], classifier_runs=outcome["classifier_runs"], first_node=look.first)
        return Labelled(node, outcome, belief, look.memory, answer)
