"""Walking a fixture home through the SDK, shared by the SDK, conventions and ROS 2 tests: a path
of the home (``path_of``), a walk by hand with node/view (``walk``), and a robot standing at one
of the home's views (``FakeRobot``) for ``label_node``."""

from __future__ import annotations

from scenepolicy_client import RotateRequest


def path_of(home, seed=3):
    from scenepolicy.data.paths import generate_paths

    return [(int(p), int(k)) for p, k in generate_paths(home, 1, seed, min_nodes=6, max_nodes=9)[0]]


def walk(c, robot, home, path, prefix="n"):
    """Walk a path by hand with node/view; returns the final answers and the first answers."""
    finals, firsts = [], []
    for t, ref in enumerate(path):
        a = c.node(robot, home.image_path(ref), node_id=f"{prefix}{t}", pose=(t, -t, 30 * ref[1]), new_path=t == 0)
        firsts.append(a)
        if isinstance(a, RotateRequest):
            a = c.view(robot, a.node_id, home.image_path(home.rotated(ref, a.angle_deg // 30)).read_bytes())
        finals.append(a)
    return finals, firsts


class FakeRobot:
    """A robot standing at a view of the home: capture() reads the view it faces, rotate(deg)
    turns it (+30 = clockwise = the next view)."""

    def __init__(self, home) -> None:
        self.home, self.at, self.turns = home, None, []

    def capture(self) -> bytes:
        return self.home.image_path(self.at).read_bytes()

    def rotate(self, deg: int) -> None:
        assert deg % 30 == 0
        self.turns.append(deg)
        self.at = self.home.rotated(self.at, deg // 30)
