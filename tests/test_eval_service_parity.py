"""The evaluation counts what the service does: the same paths walked by the eval's look-around walk
(``training.gated.gated_eval``, on the per-view arrays) and through a real server by ``make demo``'s replay
(``clients.replay.walk_path``) give the same decision, the same classified views (so the same turns)
and the same label at every node, and so the same rotations, views and turn degrees per node.

Two bundles: the tests' tiny gated bundle on a fixture home (its scripted head turns at every node),
and the shipped ``models/default`` on a small generated home with photo panels (slow; it needs the
photos, ``make places5``)."""

from __future__ import annotations

import asyncio
import os

import pytest

from scenepolicy.clients.local_server import ServerProcess
from scenepolicy.data import metrics as M

PATHS, SEED = 12, 3


def eval_walk(bundle_dir, home, paths, cache):
    """Records per path, per node, as ``scenepolicy eval`` walks Ours on a gated bundle."""
    from scenepolicy.bundle import load_bundle
    from scenepolicy.training.baselines import truth_indices
    from scenepolicy.training.gated.gated_eval import GatedPolicy, home_arrays, walk_results
    from scenepolicy.training.gated.lookaround_env import PathSet
    from scenepolicy.training.onnx_models import OrtClassifier, home_arrays_for

    bundle = load_bundle(bundle_dir)
    policy = GatedPolicy.from_bundle(bundle)
    arrays = [home_arrays_for(home, OrtClassifier(bundle, 2), None, cache)]
    path_set = PathSet.build(home_arrays([home], arrays, policy.gate, [truth_indices(home, bundle.labels)], cache), [paths])
    return walk_results(policy, path_set, [paths], policy.default_price, pose=True)[0], bundle.labels


def service_walk(url, home, paths):
    """The same paths through the server, one robot, as the replay of ``make demo`` walks them."""
    from scenepolicy.clients.replay import walk_path
    from scenepolicy_client import AsyncClient

    async def walk():
        async with AsyncClient(url, deadline=None) as client:
            out = [await walk_path(client, "parity", home, i, path, "parity") for i, path in enumerate(paths)]
            await client.end("parity")
            return out

    return asyncio.run(walk())


def assert_same_walks(bundle_dir, home, tmp_path):
    from scenepolicy.clients.replay import paths_for

    paths = paths_for(home, PATHS, SEED)
    walked, labels = eval_walk(bundle_dir, home, paths, tmp_path / "cache")
    with ServerProcess(bundle_dir, tmp_path / "logs") as server:
        served = service_walk(server.url, home, paths)
    assert [len(p) for p in walked] == [len(p) for p in served] == [len(p) for p in paths]
    for i, (ours, theirs) in enumerate(zip(walked, served)):
        for t, (e, s) in enumerate(zip(ours, theirs)):
            where = f"path {i} node {t}"
            assert M.decision_of(e) == s.decision, where
            assert e.classified == s.classified, where  # the same views in the same order: the same turns
            assert M.turn_steps(e.initial, e.classified) == M.turn_steps(s.initial, s.classified), where
            assert labels[e.label] == s.label, where
    mine, theirs = M.count(walked).figures(), M.count(served).figures()
    for key in ("acc", "runs_per_node", "inherit_rate") + M.LOOK_AROUND:
        assert mine[key] == pytest.approx(theirs[key], abs=1e-12), key
    assert mine["rotations_per_node"] > 0  # the walks turned the robot: the counts are not all zero
    return mine


def test_eval_counts_equal_the_service_on_the_tiny_gated_bundle(gated_bundle, tmp_path):
    from avd_fixture import write_avd_folder
    from scenepolicy.data.avd import load_home

    home = load_home(write_avd_folder(tmp_path / "homes", n_points=16, name="Home_031_1", scene=31, cols=4, image_size=16,
                                      rooms=("bathroom", "kitchen"), seed=5))
    figures = assert_same_walks(gated_bundle, home, tmp_path)
    # the scripted head turns at every node (rotate_0 then -30 at a path's first node, +60 then -30 at the others)
    assert figures["rotations_per_node"] == 1.0 and figures["views_per_node"] == 2.0


@pytest.mark.slow
def test_eval_counts_equal_the_service_on_the_shipped_bundle(tmp_path):
    from scenepolicy.data.avd import load_homes
    from scenepolicy.data.places import REPO
    from scenepolicy.errors import UserError
    from scenepolicy.sim.cached_homes import HomeSet, cached_homes

    try:
        folder = cached_homes(HomeSet("parity", 1, 20271, 60, 1.0, points=(20, 40)))
    except UserError as e:
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(f"the photos are missing and CI is set: {e}")
        pytest.skip(f"no photos for the generated home: {e}")
    figures = assert_same_walks(REPO / "models" / "default", load_homes(folder)[0], tmp_path)
    assert figures["views_per_node"] > 0
