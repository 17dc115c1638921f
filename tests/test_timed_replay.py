"""The timed replay behind ``mct``: every method's node replayed in turn at each sampled
position, with the real ONNX graphs of a tiny bundle on a tiny AVD-layout home."""

import pytest

from scenepolicy.data.metrics import NodeResult
from scenepolicy.labelling import LabellingRule
from scenepolicy.training.timed_replay import NodeReplay, time_interleaved


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from avd_fixture import write_avd_folder
    from scenepolicy.export.tiny_bundle import make_tiny_bundle

    from scenepolicy.bundle import load_bundle
    from scenepolicy.data.avd import load_homes
    from scenepolicy.training.onnx_models import OrtClassifier

    root = tmp_path_factory.mktemp("replay")
    write_avd_folder(root / "homes", n_points=6, name="Home_011_1", scene=11, cols=3, image_size=16, seed=0)
    bundle = make_tiny_bundle(root / "bundle", size=32)
    return load_homes(root / "homes")[0], OrtClassifier(load_bundle(bundle), threads=1)


class CallOrder:
    """The real classifier, noting which replay called its backbone (to see the turns taken)."""

    def __init__(self, inner, log: list, tag: str):
        self.inner, self.log, self.tag = inner, log, tag
        self.labels, self.input_spec, self.threads, self.backend = inner.labels, inner.input_spec, inner.threads, inner.backend

    def backbone(self, images):
        self.log.append(self.tag)
        return self.inner.backbone(images)

    def head(self, features):
        return self.inner.head(features)


def _nodes(home, classify: bool) -> list:
    out = []
    for p in range(4):
        v = (p, 0)
        out.append((home, NodeResult(point=p, initial=v, action=None, classified=(v,) if classify else (), label=0,
                                     score=0.5, correct=True, inherited=not classify)))
    return out


def test_methods_take_turns_and_count_only_their_own_work(setup):
    home, clf = setup
    log: list = []
    every = NodeReplay(_nodes(home, True), CallOrder(clf, log, "a"), rule=LabellingRule("bayes", 0.9))
    same = NodeReplay(_nodes(home, True), CallOrder(clf, log, "b"), rule=LabellingRule("bayes", 0.9))
    never = NodeReplay(_nodes(home, False), CallOrder(clf, log, "c"))
    t_every, t_same, t_never = time_interleaved([every, same, never], repeats=3, warmup=0)
    # 4 positions x 3 repeats for each method that classifies, none for the one that inherits
    assert log.count("a") == log.count("b") == 12 and "c" not in log
    # at each position the methods go in turns whose first mover rotates, so neither always runs first
    assert log != ["a", "b"] * 12 and log[:2] == ["a", "b"] and log[2:4] == ["b", "a"]
    assert t_every.nodes_timed == t_same.nodes_timed == t_never.nodes_timed == 4
    assert t_every.parts_ms["backbone"] > 0 and t_every.decode_ms_per_node > 0
    assert t_never.parts_ms["backbone"] == 0.0 and t_never.decode_ms_per_node < t_every.decode_ms_per_node
    assert t_never.ms_per_node < t_every.ms_per_node
    # a node's median run counts: the parts (of that run) add up to no more than its total
    assert sum(t_every.parts_ms.values()) <= t_every.ms_per_node + 1e-6


def test_replays_must_share_the_sampled_positions(setup):
    home, clf = setup
    with pytest.raises(ValueError, match="same sampled positions"):
        time_interleaved([NodeReplay(_nodes(home, True), clf), NodeReplay(_nodes(home, True)[:2], clf)])
    with pytest.raises(ValueError, match="no nodes"):
        NodeReplay([], clf)
