"""The shipped look-around task as a Gymnasium env (``scenepolicy/LookAround-v0``): one robot
walking one path with the walk, state, mask and rewards that ``scenepolicy train gated`` learns on
(``training.gated.lookaround_env.LookAround``) and that the service decides with.

One episode = one path; one step = one decision. At each node the robot may turn and classify a
view (actions 0-4: -60, -30, 0, +30, +60 degrees from the arrival heading), then accept the
belief's label (action 5), or inherit the previous node's belief without a view (action 5 before
any view). Rewards: +1 for each node labelled right, minus the run price per classified view,
minus the turn price per 30 degrees turned. The observation is the policy's state vector
(``scenepolicy.gated_state.state_vector`` in the bundle's layout): beliefs, gate scene scores and
similarities, what was done at the node, the pose change, and the two prices, so one learner can
span the accuracy/effort frontier.

An action the mask forbids (a view already classified, a fourth view, inheriting at a path's
first node) is replaced by the one the mask always allows there: accept after a view, classify the
frame in hand (rotate_0) before one; ``info["masked"]`` says so. ``action_masks()`` gives the mask
to learners that use it (sb3-contrib's MaskablePPO), and ``info["action_mask"]`` carries it too.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from scenepolicy import gated_state as G
from scenepolicy.actions import ACTIONS, N_ACTIONS, ROTATE_0
from scenepolicy.errors import UserError
from scenepolicy.training.gated.lookaround_env import HomeArrays, LookAround, PathSet

# the price ranges `scenepolicy train gated` draws from (training.gated.train_gated.GatedConfig's defaults)
RUN_PRICE_RANGE = (0.01, 0.8)  # per classifier run, log-uniform
TURN_PRICE_RANGE = (0.0, 0.05)  # per 30 degrees turned, uniform
POSE_ABSENT = 0.5  # share of episodes walked without the pose
_SIGNED = ("gate_similarity", "run_similarity")  # cosines: the only parts below 0


class LookAroundEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, homes: list[HomeArrays], paths_by_home: list[list], *, parts=G.LAYOUT_PARTS, stay_prob: float = 0.95,
                 run_price: float | None = None, turn_price: float | None = None, pose_absent: float = POSE_ABSENT):
        if not any(paths_by_home):
            raise UserError("LookAround-v0: the homes gave no paths (homes of a few scan points only?)")
        self.paths = PathSet.build(homes, paths_by_home)
        self.parts, self.stay_prob, self.pose_absent = tuple(parts), stay_prob, pose_absent
        self.run_price, self.turn_price = run_price, turn_price
        self.labels_n = self.paths.n_labels
        # train gated's price ranges, widened to a fixed price beyond them
        run_hi, turn_hi = max(RUN_PRICE_RANGE[1], run_price or 0.0), max(TURN_PRICE_RANGE[1], turn_price or 0.0)
        lo, hi = [], []
        for name, width in G.state_layout(self.labels_n, self.parts):
            if name == "price":
                lo += [0.0, 0.0]
                hi += [run_hi, turn_hi]
            else:
                lo += [-1.0 if name in _SIGNED else 0.0] * width
                hi += [1.0] * width
        self.observation_space = spaces.Box(np.array(lo, np.float32), np.array(hi, np.float32), dtype=np.float32)
        self.action_space = spaces.Discrete(N_ACTIONS)
        self._walker: LookAround | None = None

    # --- episode draws
    def _price(self, options: dict) -> tuple[float, float]:
        if "price" in options:
            run, turn = float(options["price"][0]), float(options["price"][1])
            top = self.observation_space.high[-2:]
            if not (0 <= run <= top[0] and 0 <= turn <= top[1]):
                raise ValueError(f"options['price'] = {(run, turn)}: this env's observation space holds run prices "
                                 f"0..{top[0]:g} and turn prices 0..{top[1]:g} (make it with run_price=, turn_price=)")
            return run, turn
        lo, hi = np.log(RUN_PRICE_RANGE[0]), np.log(RUN_PRICE_RANGE[1])
        run = self.run_price if self.run_price is not None else float(np.exp(self.np_random.uniform(lo, hi)))
        turn = self.turn_price if self.turn_price is not None else float(self.np_random.uniform(*TURN_PRICE_RANGE))
        return run, turn

    def _obs(self) -> np.ndarray:
        # float32 rounding can put a cosine or an entropy a hair outside its bound
        return np.clip(self._walker.state()[0], self.observation_space.low, self.observation_space.high)

    def action_masks(self) -> np.ndarray:
        """Which of the six actions are allowed now (bool)."""
        if self._walker is None:
            raise gym.error.ResetNeeded("call reset() first")
        return self._walker.mask()[0].copy()

    # --- gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        n_paths = len(self.paths.length)
        path = int(options["path"]) if "path" in options else int(self.np_random.integers(n_paths))
        if not 0 <= path < n_paths:
            raise ValueError(f"options['path'] = {path}: this env has paths 0..{n_paths - 1}")
        price = self._price(options)
        pose = bool(options["pose"]) if "pose" in options else bool(self.np_random.random() >= self.pose_absent)
        self._walker = LookAround(self.paths, np.array([path]), np.array([price], np.float32), np.array([pose]),
                                  self.stay_prob, record=True, parts=self.parts)
        return self._obs(), {"path": path, "price": price, "pose": pose, "action_mask": self.action_masks()}

    def step(self, action):
        if self._walker is None:
            raise gym.error.ResetNeeded("call reset() first")
        if self._walker.done[0]:
            raise gym.error.ResetNeeded("the path is walked: call reset()")
        wanted = int(action)
        if not 0 <= wanted < N_ACTIONS:
            raise ValueError(f"action {wanted} outside 0..{N_ACTIONS - 1}")
        mask = self.action_masks()
        taken = wanted if mask[wanted] else (G.ACCEPT if mask[G.ACCEPT] else ROTATE_0)
        had_view = bool(self._walker.n_views[0] > 0)
        reward, ended = self._walker.step(np.array([taken]))
        name = ACTIONS[taken] if taken != G.ACCEPT or not had_view else "accept"
        info = {"action": name, "masked": taken != wanted, "node_ended": bool(ended[0])}
        if ended[0]:
            node = self._walker.nodes[0][-1]
            info.update(label=node["label"], truth=node["truth"], correct=node["label"] == node["truth"],
                        views=len(node["classified"]))
        terminated = bool(self._walker.done[0])
        info["action_mask"] = self._walker.mask()[0].copy()
        return self._obs(), float(reward[0]), terminated, False, info


def lookaround_arrays(homes, bundle, cache: Path, threads: int = 1) -> list[HomeArrays]:
    """Per-view arrays of ``homes`` for the walk: ``bundle``'s classifier probabilities and its gate's
    features and scene probabilities, read from ``cache`` when there (computed and written otherwise)."""
    from scenepolicy.training.gated.gated_eval import BundleGate, home_arrays
    from scenepolicy.training.onnx_models import OrtClassifier, home_arrays_for
    from scenepolicy.training.paper.walk import truth_indices

    clf = OrtClassifier(bundle, threads)
    arrays = [home_arrays_for(h, clf, None, cache) for h in homes]
    return home_arrays(homes, arrays, BundleGate(bundle, threads), [truth_indices(h, bundle.labels) for h in homes], cache)


def make_lookaround_env(
    homes: str | Path | None = None,
    bundle: str | Path | None = None,
    *,
    run_price: float | None = None,
    turn_price: float | None = None,
    pose_absent: float = POSE_ABSENT,
    n_paths_per_home: int = 100,
    path_seed: int = 0,
    min_nodes: int = 4,
    max_nodes: int = 12,
    cache: str | Path | None = None,
    threads: int = 2,
) -> LookAroundEnv:
    """``LookAroundEnv`` on the homes under ``homes`` (a home folder or a folder of them; default:
    one small generated home, ``training.gym_defaults``) with a gated bundle's classifier, gate and
    state layout (default: the shipped ``models/default``). ``run_price`` / ``turn_price``: fixed
    prices (default: drawn per episode as ``train gated`` draws them); ``pose_absent``: the share
    of episodes without the pose; ``cache``: the per-view array folder (default ``runs/cache/arrays``)."""
    from scenepolicy.bundle import load_bundle
    from scenepolicy.data.avd import load_homes
    from scenepolicy.data.paths import generate_paths, home_seed
    from scenepolicy.training.gym_defaults import env_folders

    homes_dir, bundle_dir, cache_dir = env_folders(homes, bundle, cache)
    b = load_bundle(bundle_dir)
    if b.policy_kind != "gated":
        raise UserError(f"{bundle_dir}: LookAround-v0 needs a gated bundle (a gate and a look-around head), "
                        f"this one's policy is {b.policy_kind!r}: pass bundle=DIR of one, such as models/default")
    loaded = load_homes(homes_dir)
    arrays = lookaround_arrays(loaded, b, cache_dir, threads)
    paths = [generate_paths(h, n_paths_per_home, home_seed(path_seed, h.name), min_nodes, max_nodes) for h in loaded]
    return LookAroundEnv(arrays, paths, parts=b.state_parts, stay_prob=b.labelling.stay_prob, run_price=run_price,
                         turn_price=turn_price, pose_absent=pose_absent)
