"""The policy's environment as a Gymnasium env, so standard RL libraries can train on it.

One step = one node of a generated path; an episode = one path. Observation: the image pair
(previous node's initial view, this node's initial view; at the first node both are the current
view) as a ``Dict`` of two uint8 ``(3, S, S)`` boxes, optionally with ``prev_probs`` (the previous
node's label distribution, uniform at the first node). ``obs="features"`` gives the cached
backbone features instead (a flat ``Box``). Six discrete actions (``scenepolicy.actions``);
reward = Algorithm 1 (``training.reward``), with the classifier's per-view probabilities and
the labelling rule deciding the node label the next node sees.

Set the learner's discount to 0 to match the paper's one-step episodes.
"""

from __future__ import annotations

from typing import Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from PIL import Image

from scenepolicy.actions import ACTIONS, N_ACTIONS
from scenepolicy.errors import UserError
from scenepolicy.labelling import LabellingRule
from scenepolicy.data.homes import Home, ViewRef


class SceneLabelEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(
        self,
        homes: Sequence[Home],
        arrays: Sequence,
        labels: Sequence[str],
        paths: Sequence[tuple[int, Sequence[ViewRef]]] | None = None,
        n_paths_per_home: int = 100,
        rule: LabellingRule = LabellingRule(),
        run_cost: float = 0.0,
        obs: str = "images",
        image_size: int = 64,
        with_prev_probs: bool = False,
        path_seed: int = 0,
    ):
        from scenepolicy.training.dqn import DQNConfig, HomeSet, make_paths

        if obs not in ("images", "features"):
            raise ValueError("obs must be 'images' or 'features'")
        self.data = HomeSet(list(homes), list(arrays), tuple(labels))
        self.paths = list(paths) if paths is not None else make_paths(self.data.homes, n_paths_per_home, path_seed, 4, 12)
        if not self.paths:
            raise ValueError("no paths")
        self.rule = rule
        self.cfg = DQNConfig(run_cost=run_cost, labelling=rule.kind, stay_prob=rule.stay_prob)
        self.obs_mode, self.size, self.with_prev_probs = obs, image_size, with_prev_probs
        n_labels = len(labels)
        self.action_space = spaces.Discrete(N_ACTIONS)
        if obs == "images":
            img = spaces.Box(0, 255, (3, image_size, image_size), np.uint8)
            d = {"prev": img, "cur": img}
            if with_prev_probs:
                d["prev_probs"] = spaces.Box(0.0, 1.0, (n_labels,), np.float32)
            self.observation_space = spaces.Dict(d)
        else:
            dim = 2 * self.data.features.shape[1] + (n_labels if with_prev_probs else 0)
            self.observation_space = spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        self._img_cache: dict[int, np.ndarray] = {}
        self._path = None

    # --- helpers
    def _image(self, row: int) -> np.ndarray:
        if row not in self._img_cache:
            path = self.data.image_path(row)
            try:
                with Image.open(path) as im:
                    im = im.convert("RGB").resize((self.size, self.size), Image.BILINEAR)
                    self._img_cache[row] = np.ascontiguousarray(np.asarray(im, np.uint8).transpose(2, 0, 1))
            except (FileNotFoundError, OSError) as e:
                raise UserError(f"{path}: cannot read image ({e})") from None
        return self._img_cache[row]

    def _obs(self):
        h, path = self._path
        cur = self.data.row(h, path[self._t])
        prev = cur if self._t == 0 else self._prev_row
        n = len(self.data.labels)
        pp = (np.full(n, 1.0 / n) if self._belief is None else self._belief).astype(np.float32)
        if self.obs_mode == "images":
            o = {"prev": self._image(prev).copy(), "cur": self._image(cur).copy()}
            if self.with_prev_probs:
                o["prev_probs"] = pp
            return o
        parts = [self.data.features[prev], self.data.features[cur]] + ([pp] if self.with_prev_probs else [])
        return np.concatenate(parts).astype(np.float32)

    # --- gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        i = int(self.np_random.integers(len(self.paths))) if not options or "path" not in options else int(options["path"])
        self._path = self.paths[i]
        self._t = 0
        self._belief = None
        self._prev_row = None
        return self._obs(), {"path": i, "first_node": True}

    def step(self, action):
        from scenepolicy.training.dqn import node_outcome

        a = int(action)
        if not 0 <= a < N_ACTIONS:
            raise ValueError(f"action {a} outside 0..{N_ACTIONS - 1}")
        h, path = self._path
        ref = path[self._t]
        out = node_outcome(self.data, self.cfg, self.rule, h, ref, self._belief)
        r = float(out.reward_vec[a])
        belief = out.beliefs[a]
        label = int(belief.argmax())
        truth = int(self.data.truth_row[self.data.row(h, ref)])
        info = {"action": ACTIONS[a], "label": label, "correct": label == truth, "reward_vector": out.reward_vec}
        self._belief = belief
        self._prev_row = self.data.row(h, ref)
        self._t += 1
        terminated = self._t >= len(path)
        obs = self._obs() if not terminated else self._last_obs_like()
        return obs, r, terminated, False, info

    def _last_obs_like(self):
        # a valid observation for the terminal step (ignored by learners when terminated)
        self._t -= 1
        o = self._obs()
        self._t += 1
        return o
