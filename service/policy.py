"""The policy of a node step, as an interface with one method per decision (``service.node_step``
calls them in order). Two implementations: ``service.lookaround.LookAroundPolicy`` for gated
bundles (the product), ``service.dqn_policy.DqnPolicy`` for the older bundle kinds
(``shared_backbone``, ``two_input``: the paper's DQN), which the service keeps serving.

A node's ``look`` is the policy's own record of the decisions so far (what it read of the frame
and of the previous node, the belief after the views classified); a node that waits for the robot
to turn keeps it in its pending record.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from enum import Enum
from typing import Any, NamedTuple

import numpy as np

from scenepolicy.service.state import Encoded, NodeDraft, Pending, PrevNode, SessionState


class Next(Enum):
    LABEL = "label"  # label the node from the belief now
    CLASSIFY = "classify"  # classify the frame in hand, then decide again
    TURN = "turn"  # the robot turns by ``angle_deg`` and sends the view


class Choice(NamedTuple):
    next: Next
    action: int  # index into ``scenepolicy.actions.ACTIONS``
    q: list[float]
    angle_deg: int | None = None  # TURN: degrees from the robot's current heading


class Labelled(NamedTuple):
    """What labelling a node records: the draft with its decision, the NodeRecord fields it lacks,
    the belief the label comes from, the memory for the next node, and the answer's own fields."""

    node: NodeDraft
    outcome: dict[str, Any]
    belief: np.ndarray
    memory: Encoded
    answer: dict[str, Any]


class Policy(ABC):
    """One method per decision of a node step."""

    @abstractmethod
    def arrive(self, state: SessionState, node: NodeDraft, frame, first: bool, clock) -> Any:
        """A new node's frame read beside the previous node's memory: the node's look."""

    @abstractmethod
    def decide(self, state: SessionState, look, in_hand: bool, clock) -> Choice:
        """What next: label, classify the frame in hand (``in_hand``: a frame not classified yet), or turn."""

    @abstractmethod
    def fuse(self, look, probs: np.ndarray, action: int) -> None:
        """A classified view (taken by ``action``) folded into the look's belief."""

    @abstractmethod
    def wait(self, look, node: NodeDraft, choice: Choice, frame, sha: str, now: float) -> tuple[Pending, dict[str, Any]]:
        """The robot turns: the pending record the store keeps, and the answer's own fields."""

    @abstractmethod
    def resume(self, pending: Pending) -> Any:
        """The look of a pending node, to go on with its view."""

    @abstractmethod
    def abandoned(self, pending: Pending):
        """A pending node labelled without its view: (its look, the frame to classify first or None)."""

    @abstractmethod
    def label(self, look, node: NodeDraft, how: str) -> Labelled:
        """Label the node (``how``: ``arrival``, ``view`` or ``abandoned``, the request that labels it)."""

    def remember(self, prev: PrevNode, look, node: NodeDraft, before: PrevNode | None) -> None:
        """What the next node's decisions read of this one beyond its memory and belief (``before``:
        the node this one followed)."""
