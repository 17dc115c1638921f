"""The path generator, its statistics, pictures and the `sim paths` command functions."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest
from PIL import Image

from scenepolicy.data.avd import AVDError, load_home
from scenepolicy.data.homes import Home
from scenepolicy.data.paths import (
    PathError,
    generate_paths,
    is_valid_path,
    path_stats,
    point_rooms,
    room_changes,
)
from scenepolicy.sim.paths_cli import path_picture, paths_add_arguments, paths_run, plot_path_stats

try:
    from avd_fixture import write_avd_folder
except ImportError:  # tests/ imported as a package
    from tests.avd_fixture import write_avd_folder

COLS = 5


@pytest.fixture(scope="module")
def home(tmp_path_factory) -> Home:
    """5x4 grid, two rooms (columns 0-2 kitchen, 3-4 living room) joined by a door in row 1."""
    root = tmp_path_factory.mktemp("homes")
    return load_home(write_avd_folder(root, n_points=20, cols=COLS, doors=(1,)))


def _check_path(home: Home, path, min_nodes=4, max_nodes=12) -> None:
    assert min_nodes <= len(path) <= max_nodes
    points = [p for p, _ in path]
    assert len(set(points)) == len(points), "a point visited twice"
    assert all(0 <= k < 12 for _, k in path)
    for (p, _), nxt in zip(path, path[1:]):
        # the step is a forward move from one of the views of p, arriving at nxt's view
        assert nxt in [home.forward.get((p, k)) for k in range(12)]


def test_paths_are_forward_walks(home: Home):
    paths = generate_paths(home, 300, seed=1)
    assert len(paths) == 300
    for path in paths:
        _check_path(home, path)
    lengths = {len(p) for p in paths}
    assert min(lengths) == 4 and max(lengths) >= 10
    # start heading is random: many different first views
    assert len({path[0][1] for path in paths}) >= 10
    assert len({path[0][0] for path in paths}) >= 15


def _straight_share(home: Home, paths) -> tuple[float, int]:
    """Share of steps that kept the heading, among steps where straight ahead was open."""
    open_ = kept = turned_blocked = 0
    for path in paths:
        seen = set()
        for (p, k), nxt in zip(path, path[1:]):
            seen.add(p)
            ahead = home.forward.get((p, k))
            if ahead is not None and ahead[0] not in seen:
                open_ += 1
                kept += ahead == nxt
            else:
                assert ahead != nxt
                turned_blocked += 1
    return kept / open_, turned_blocked


def test_keeps_heading_and_turns(home: Home):
    """Wandering walks: straight on where open (but for turn_prob), turning where blocked."""
    share, blocked_turns = _straight_share(home, generate_paths(home, 400, seed=2, goal_prob=0.0))
    assert 0.68 < share < 0.82  # default turn_prob 0.25 where straight is open
    assert blocked_turns > 0  # where straight is blocked the walk turns
    assert _straight_share(home, generate_paths(home, 200, seed=2, turn_prob=0.0, goal_prob=0.0))[0] == 1.0
    # turn_prob 1 turns wherever another way is open
    assert _straight_share(home, generate_paths(home, 200, seed=2, turn_prob=1.0, goal_prob=0.0))[0] < 0.1


def _moves_between(home: Home, a: int) -> dict[int, int]:
    """Fewest forward moves from point a to every point (computed here, not by the module)."""
    dist, todo = {a: 0}, [a]
    while todo:
        p = todo.pop(0)
        for (q, _k), (r, _) in home.forward.items():
            if q == p and r not in dist:
                dist[r] = dist[p] + 1
                todo.append(r)
    return dist


def test_goal_walks_take_shortest_routes_and_cross_rooms(home: Home):
    goal = generate_paths(home, 300, seed=11, goal_prob=1.0)
    for path in goal:
        _check_path(home, path)
        assert len(path) - 1 == _moves_between(home, path[0][0])[path[-1][0]]
    wander = generate_paths(home, 300, seed=11, goal_prob=0.0)
    changes = lambda ps: sum(room_changes(home, p) for p in ps) / len(ps)  # noqa: E731
    assert changes(goal) > 1.5 * changes(wander) > 0


def test_seeded_and_deterministic(home: Home):
    a = generate_paths(home, 50, seed=7)
    assert a == generate_paths(home, 50, seed=7)
    assert a != generate_paths(home, 50, seed=8)
    assert generate_paths(home, 0, seed=7) == []


def test_is_valid_path(home: Home):
    path = generate_paths(home, 1, seed=9, min_nodes=5, max_nodes=5)[0]
    assert is_valid_path(home, path)
    assert not is_valid_path(home, path + [path[0]])  # a point twice
    p0 = path[0][0]
    reachable = {home.forward.get((p0, k)) for k in range(12)}
    far = next((q, 0) for q in range(len(home.points)) if q != p0 and (q, 0) not in reachable and q not in {p for p, _ in path})
    assert not is_valid_path(home, [path[0], far])  # not a forward move


def test_node_bounds(home: Home):
    for path in generate_paths(home, 100, seed=3, min_nodes=6, max_nodes=6):
        _check_path(home, path, 6, 6)


def test_room_changes_only_through_the_door(home: Home):
    paths = generate_paths(home, 400, seed=4)
    changes = [room_changes(home, p) for p in paths]
    assert sum(changes) > 0
    for path in paths:
        for (p, _), (q, _) in zip(path, path[1:]):
            if home.points[p].label != home.points[q].label:
                assert p // COLS == q // COLS == 1  # the door is in row 1


def test_clear_errors(tmp_path: Path, home: Home):
    small = load_home(write_avd_folder(tmp_path, n_points=3))
    with pytest.raises(PathError, match="3 scan point"):
        generate_paths(small, 5, seed=0)
    isolated = Home(name="Home_X", root=tmp_path, points=home.points, forward={}, labels=home.labels)
    with pytest.raises(PathError, match="forward") as e:
        generate_paths(isolated, 5, seed=0)
    assert "Home_X" in str(e.value)
    with pytest.raises(PathError, match="min_nodes"):
        generate_paths(home, 5, seed=0, min_nodes=5, max_nodes=4)


def test_path_stats(home: Home):
    paths = generate_paths(home, 120, seed=5)
    stats = path_stats([home], {home.name: paths})
    assert stats["paths"] == 120 == sum(stats["paths_by_nodes"].values())
    assert stats["nodes"] == sum(len(p) for p in paths) == sum(stats["nodes_by_scene"].values())
    assert all(k >= 4 for k in stats["paths_by_nodes"])
    assert list(stats["nodes_by_scene"])[:5] == list(home.labels)
    kitchen = sum(1 for p in paths for ref in p if home.label_of(ref) == "kitchen")
    assert stats["nodes_by_scene"]["kitchen"] == kitchen
    assert stats["room_changes_per_path"] == pytest.approx(sum(room_changes(home, p) for p in paths) / 120)
    assert stats == path_stats([home], [paths])
    json.dumps(stats)


def test_rooms_from_simulator_home_json(tmp_path: Path):
    """With the simulator's home.json, room changes count rooms (here: one per grid column,
    so also steps between two points of one scene type), not label changes."""
    home_dir = write_avd_folder(tmp_path, n_points=12, cols=4)
    home = load_home(home_dir)
    assert point_rooms(home) is None
    doc = {"points": [{"index": p.index, "cluster_id": int(p.cluster_id), "room": p.index % 4} for p in home.points]}
    (home_dir / "home.json").write_text(json.dumps(doc))
    rooms = point_rooms(home)
    assert rooms == [i % 4 for i in range(12)]
    paths = generate_paths(home, 100, seed=1)
    by_room = [room_changes(home, p, rooms) for p in paths]
    by_label = [room_changes(home, p) for p in paths]
    assert all(r >= s for r, s in zip(by_room, by_label)) and sum(by_room) > sum(by_label)
    stats = path_stats([home], [paths])
    assert stats["rooms_from_home_json"] == 1
    assert stats["room_changes_per_path"] == pytest.approx(sum(by_room) / 100)
    assert stats["scene_changes_per_path"] == pytest.approx(sum(by_label) / 100)


def test_pictures(tmp_path: Path, home: Home):
    paths = generate_paths(home, 40, seed=6)
    png = plot_path_stats(path_stats([home], [paths]), tmp_path / "fig3.png")
    assert Image.open(png).size[0] > 600
    pic = path_picture(home, paths, tmp_path / "sub" / "paths.png")
    assert Image.open(pic).size[0] > 400


def test_cli_functions(tmp_path: Path, capsys):
    write_avd_folder(tmp_path / "data", n_points=9, name="Home_001_1")
    write_avd_folder(tmp_path / "data", n_points=12, name="Home_002_1", scene=2)
    parser = argparse.ArgumentParser()
    paths_add_arguments(parser)
    out = tmp_path / "stats.png"
    args = parser.parse_args(["--data", str(tmp_path / "data"), "--paths", "30", "--seed", "3", "--out", str(out), "--json"])
    assert paths_run(args) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["homes"] == 2 and stats["paths"] == 60
    assert set(stats["per_home"]) == {"Home_001_1", "Home_002_1"}
    assert out.is_file()
    # the same seed gives the same numbers; text output names the distributions
    args.json = False
    assert paths_run(args) == 0
    text = capsys.readouterr().out
    assert "paths by node count" in text and "nodes by scene type" in text and "room changes per path" in text
    with pytest.raises(AVDError, match="no such folder"):
        paths_run(parser.parse_args(["--data", str(tmp_path / "none")]))
    with pytest.raises(PathError, match="--paths"):
        paths_run(parser.parse_args(["--data", str(tmp_path / "data"), "--paths", "0"]))


def test_data_layer_runs_without_torch(tmp_path: Path):
    """The serving install has no torch: loading a home and making paths must not need it,
    and importing the modules must not pull in matplotlib or scipy."""
    import subprocess
    import sys

    home = write_avd_folder(tmp_path, n_points=6)
    code = f"""
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name == "torch" or name.startswith("torch."):
            raise ImportError("torch blocked")
sys.meta_path.insert(0, Block())
import scenepolicy.data.avd, scenepolicy.data.paths
assert "matplotlib" not in sys.modules and "scipy" not in sys.modules
home = scenepolicy.data.avd.load_home({str(home)!r})
paths = scenepolicy.data.paths.generate_paths(home, 5, seed=0)
assert len(paths) == 5 and "torch" not in sys.modules
print("ok")
"""
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
