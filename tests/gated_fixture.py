"""A tiny gated bundle for tests: the tiny shared bundle's classifier, a tiny random gate, and a
look-around head whose weights are written by hand so that its decisions are known:

- first node of a path (``first_node`` = 1, no view yet): classify the frame in hand (rotate_0);
- any other node, no view yet: inherit when the run price is high (>= 0.5), else turn +60;
- after one view: turn -30 (a second view, 90 degrees back counter-clockwise from +60);
- after two views: accept.

The head is a ``training.gated.train_gated.QNet`` whose first layer copies the views-taken one-hot,
the first-node flag and the run price into hidden units and whose last layer scores actions
from them, so the export and the ONNX parity check run on a real checkpoint.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from scenepolicy import gated_state as G
from scenepolicy.actions import INHERIT

ROT_M30, ROT_0, ROT_P60 = 1, 2, 4


class _TinyGate(torch.nn.Module):
    def __init__(self):
        super().__init__()
        torch.manual_seed(3)
        self.conv = torch.nn.Conv2d(3, 8, 3, stride=2)
        self.lin = torch.nn.Linear(8, 32)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.lin(torch.relu(self.conv(image)).mean(dim=(2, 3))))


def _scripted_head(n_labels: int, parts=G.LAYOUT_PARTS, jitter: float = 0.0, seed: int = 5,
                   first_node_turns: bool = False) -> torch.nn.Module:
    """The scripted head over the state of ``parts``; ``jitter`` > 0 adds three hidden units with
    small random weights on every input, so that every part of the state moves the q values
    (by far less than the script's margins, which still decide). ``first_node_turns``: the first
    node turns +60 before any view, like every other node at a low price."""
    from scenepolicy.training.gated.train_gated import QNet

    layout = G.state_layout(n_labels, parts)
    offsets, o = {}, 0
    for name, width in layout:
        offsets[name] = o
        o += width
    net = QNet(o, 8)
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        l1, l2, l3 = net.net[0], net.net[2], net.net[4]
        v = offsets["views_taken"]
        l1.weight[0, v] = 1.0      # h0: no view yet
        l1.weight[1, v + 1] = 1.0  # h1: one view
        l1.weight[2, v + 2] = 1.0  # h2: two views
        l1.weight[3, offsets["first_node"]] = 1.0  # h3: first node
        l1.weight[4, offsets["price"]] = 1.0       # h4: run price
        for i in range(5):
            l2.weight[i, i] = 1.0
        l3.bias[:] = -5.0
        l3.weight[ROT_P60, 0] = 4.0   # no view yet: +60 ...
        if not first_node_turns:
            l3.weight[ROT_0, 3] = 20.0    # ... unless first node: classify the frame in hand
        l3.weight[INHERIT, 0] = 3.0   # no view yet and price >= 0.5: inherit wins over +60
        l3.weight[INHERIT, 4] = 2.0
        l3.weight[ROT_M30, 1] = 6.0   # one view: turn to -30
        l3.weight[INHERIT, 2] = 6.0   # two views: accept
        if jitter:
            g = torch.Generator().manual_seed(seed)
            l1.weight[5:8] = jitter * torch.randn(3, o, generator=g)
            l1.bias[5:8] = 1.0
            l2.weight[5:8, 5:8] = torch.eye(3)
            l3.weight[:, 5:8] = jitter * torch.randn(6, 3, generator=g)
    return net


def jittered_head(n_labels: int, parts=G.LAYOUT_PARTS) -> torch.nn.Module:
    """The scripted decisions, with q values that depend on the whole state (state parity tests)."""
    return _scripted_head(n_labels, parts, jitter=0.1)


def first_turn_head(n_labels: int, parts=G.LAYOUT_PARTS) -> torch.nn.Module:
    """The scripted decisions, except that a path's first node turns +60 before any view (its
    answer is ``rotate`` with no view classified yet)."""
    return _scripted_head(n_labels, parts, first_node_turns=True)


def make_tiny_gated_bundle(out: Path, shared_bundle: Path, default_price=(0.25, 0.02), head=None,
                           parts=G.LAYOUT_PARTS) -> Path:
    """The tiny gated bundle; ``head`` (a QNet over the state of ``parts``) replaces the scripted one."""
    from scenepolicy.export import gated_bundle
    from scenepolicy.training.onnx_graphs import export_graph
    from scenepolicy.bundle import load_bundle
    from scenepolicy.training.gated.train_gated import GatedConfig, save_policy

    src = load_bundle(shared_bundle)
    n = len(src.labels)
    work = out.parent / (out.name + "-parts")
    gate = work / "gate"
    gate.mkdir(parents=True, exist_ok=True)
    size = src.input_spec.height
    export_graph(_TinyGate().eval(), [torch.zeros(2, 3, size, size)], ["image"], ["features"], gate / "gate_backbone.onnx")
    torch.manual_seed(4)

    class _Head(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.lin = torch.nn.Linear(32, n)

        def forward(self, features):
            return torch.softmax(self.lin(features), -1)

    export_graph(_Head().eval(), [torch.zeros(2, 32)], ["features"], ["probs"], gate / "gate_head.onnx")
    (gate / "gate.json").write_text(json.dumps({"input": src.input_spec.to_dict(), "labels": list(src.labels),
                                                "backbone": "tiny random conv (tests)", "val_single_view": None}))
    ckpt = work / "policy.pt"
    cfg = GatedConfig(hidden=8, run_similarity="run_similarity" in parts, state="label_free" if G.label_free(parts) else "label_aware")
    save_policy(ckpt, _scripted_head(n, parts) if head is None else head, cfg, src.labels,
                {"default_price": list(default_price), "seed": 0})
    args = argparse.Namespace(classifier_bundle=str(shared_bundle), gate=str(gate), policy=str(ckpt), out=str(out),
                              name="tiny-gated", version="0.0.1", n_parity=64, max_runs_per_node=None)
    gated_bundle.run(args)
    return out
