"""The policy's environment as a Gymnasium env, so standard RL libraries can train on it.

From a folder of homes (AVD layout, e.g. written by ``scenepolicy sim generate``) and a model
bundle (whose classifier gives the per-view features and label probabilities)::

    import gymnasium as gym

    env = gym.make("scenepolicy.training:scenepolicy/NodeLabelling-v0", homes="data/homes/train",
                   bundle="models/default", render_mode="rgb_array")

With no folders it runs on one small generated home and the shipped bundle
(``training.gym_defaults``). ``make_env`` (the registered entry point) takes the same keywords:
``obs`` ("images" or "features"), ``image_size``, ``with_prev_probs``, ``n_paths_per_home``,
``path_seed``, ``run_cost``, ``labelling`` (default: the bundle's rule), ``cache`` (the folder of
the per-view arrays, default ``runs/cache/arrays``), ``threads`` and ``render_mode``.
``SceneLabelEnv`` itself takes loaded homes and their arrays.

One step = one node of a generated path; an episode = one path. Observation: the image pair
(previous node's initial view, this node's initial view; at the first node both are the current
view) as a ``Dict`` of two uint8 ``(3, S, S)`` boxes, optionally with ``prev_probs`` (the previous
node's label distribution, uniform at the first node, in [0, 1]). ``obs="features"`` gives the
cached backbone features instead (a flat ``Box`` of the two nodes' features, plus
``prev_probs``): its bounds are, per feature, the smallest and largest value over every view of
the env's homes, which are exactly the values it can show. Six discrete actions
(``scenepolicy.actions``); reward = Algorithm 1 (``training.paper.reward``), with the classifier's
per-view probabilities and the labelling rule deciding the node label the next node sees.

Render modes: ``"rgb_array"`` returns an image (uint8, H x W x 3) of the current node's view
beside the home's map (scan points coloured by true label, the path so far coloured by the
labels given, wrong ones crossed, the current node ringed) and a caption; ``"human"`` writes
the same image to ``render_path`` (default ``runs/gym/node_labelling.png`` under the working folder) at
every reset and step, for an image viewer that reloads it.

Set the learner's discount to 0 to match the paper's one-step episodes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from PIL import Image

from scenepolicy.actions import ACTIONS, N_ACTIONS
from scenepolicy.errors import UserError
from scenepolicy.labelling import LabellingRule
from scenepolicy.data.homes import Home, ViewRef
from scenepolicy.training import register_envs  # noqa: F401  (re-exported; importing the package registered the id)


class SceneLabelEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 2}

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
        render_mode: str | None = None,
        render_path: str | Path = "runs/gym/node_labelling.png",
    ):
        from scenepolicy.training.paper.paper_task import DQNConfig, HomeSet, make_paths

        if obs not in ("images", "features"):
            raise ValueError("obs must be 'images' or 'features'")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r}: use one of {self.metadata['render_modes']} or None")
        self.render_mode = render_mode
        self.render_path = Path(render_path)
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
            lo, hi = _feature_range(self.data.features)
            parts_lo, parts_hi = [lo, lo], [hi, hi]
            if with_prev_probs:
                parts_lo.append(np.zeros(n_labels, np.float32))
                parts_hi.append(np.ones(n_labels, np.float32))
            self.observation_space = spaces.Box(np.concatenate(parts_lo), np.concatenate(parts_hi), dtype=np.float32)
        self._img_cache: dict[int, np.ndarray] = {}
        self._path = None
        self._history: list[dict] = []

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
        self._history = []
        obs = self._obs()
        if self.render_mode == "human":
            self.render()
        return obs, {"path": i, "first_node": True}

    def step(self, action):
        from scenepolicy.training.paper.paper_task import node_outcome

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
        self._history.append({"point": int(ref[0]), "label": label, "correct": label == truth, "action": ACTIONS[a], "reward": r})
        self._belief = belief
        self._prev_row = self.data.row(h, ref)
        self._t += 1
        terminated = self._t >= len(path)
        obs = self._obs() if not terminated else self._last_obs_like()
        if self.render_mode == "human":
            self.render()
        return obs, r, terminated, False, info

    # --- rendering
    def render(self):
        """``rgb_array``: the picture as a uint8 (H, W, 3) array; ``human``: the picture written
        to ``render_path`` (returns None); no render mode: None."""
        if self.render_mode is None:
            return None
        frame = self._frame()
        if self.render_mode == "human":
            self.render_path.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(frame).save(self.render_path)
            return None
        return frame

    def _frame(self, size: int = 256) -> np.ndarray:
        from PIL import ImageDraw

        W, H, cap = 2 * size + 12, size + 8, 68
        img = Image.new("RGB", (W, H + cap), (255, 255, 255))
        d = ImageDraw.Draw(img)
        if self._path is None:
            d.text((8, H // 2), "call reset() first", fill=(0, 0, 0))
            return np.asarray(img, np.uint8).copy()
        h, path = self._path
        home = self.data.homes[h]
        t = min(self._t, len(path) - 1)
        ref = path[t]
        try:
            with Image.open(self.data.image_path(self.data.row(h, ref))) as im:
                view = im.convert("RGB").resize((size, size), Image.BILINEAR)
        except (FileNotFoundError, OSError):
            view = Image.new("RGB", (size, size), (200, 200, 200))
        img.paste(view, (4, 4))
        # the map: scan points by true label, the path so far by the labels given
        labels = list(self.data.labels)
        palette = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
                   (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
        col = {lab: palette[i % len(palette)] for i, lab in enumerate(labels)}
        xs = [p.position[0] for p in home.points]
        zs = [p.position[1] for p in home.points]
        span = max(max(xs) - min(xs), max(zs) - min(zs), 1e-6)
        ox, pad = size + 8, 14
        sc = (size - 2 * pad) / span

        def at(i: int) -> tuple[float, float]:
            return ox + pad + (xs[i] - min(xs)) * sc, 4 + pad + (max(zs) - zs[i]) * sc

        d.rectangle((ox, 4, ox + size, 4 + size), outline=(210, 210, 210), fill=(250, 250, 250))
        for i, pnt in enumerate(home.points):
            x, y = at(i)
            c = tuple(int(0.45 * v + 0.55 * 255) for v in col.get(pnt.label, (0, 0, 0)))
            d.ellipse((x - 3, y - 3, x + 3, y + 3), fill=c)
        pts = [at(p) for p, _ in path[: t + 1]]
        if len(pts) > 1:
            d.line(pts, fill=(90, 90, 90), width=2)
        for k, rec in enumerate(self._history[: t + 1]):
            x, y = at(rec["point"])
            d.ellipse((x - 6, y - 6, x + 6, y + 6), fill=col.get(labels[rec["label"]], (0, 0, 0)), outline=(0, 0, 0))
            if not rec["correct"]:
                d.line((x - 5, y - 5, x + 5, y + 5), fill=(214, 39, 40), width=2)
                d.line((x - 5, y + 5, x + 5, y - 5), fill=(214, 39, 40), width=2)
        x, y = at(ref[0])
        d.ellipse((x - 10, y - 10, x + 10, y + 10), outline=(0, 0, 0), width=2)
        # caption and legend
        truth = home.points[ref[0]].label
        last = self._history[-1] if self._history else None
        line1 = f"{home.name}  node {t + 1}/{len(path)}  point {ref[0]} view {ref[1]}  truth: {truth}"
        line2 = ("first node: no action yet" if last is None else
                 f"last step: {last['action']} -> {labels[last['label']]} ({'right' if last['correct'] else 'wrong'}), reward {last['reward']:g}")
        d.text((6, H + 2), line1, fill=(0, 0, 0))
        d.text((6, H + 16), line2, fill=(0, 0, 0))
        x = 6
        for lab in labels:
            d.ellipse((x, H + 34, x + 9, H + 43), fill=col[lab])
            d.text((x + 12, H + 32), lab, fill=(0, 0, 0))
            x += 16 + int(d.textlength(lab))
        d.text((6, H + 50), "map: small dots = true label, big dots = label given, x = wrong, ring = this node", fill=(60, 60, 60))
        return np.asarray(img, np.uint8).copy()

    def _last_obs_like(self):
        # a valid observation for the terminal step (ignored by learners when terminated)
        self._t -= 1
        o = self._obs()
        self._t += 1
        return o


def _feature_range(features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature minimum and maximum over the rows (views) that have features (float32)."""
    f = np.asarray(features, np.float32)
    ok = np.isfinite(f).all(axis=1)
    if not ok.any():
        raise UserError("no view has finite features: recompute the per-view arrays")
    return f[ok].min(axis=0).astype(np.float32), f[ok].max(axis=0).astype(np.float32)


_ARRAYS: dict[tuple, object] = {}  # per process: (home folder, its files, the models) -> per-view arrays


def make_env(
    homes: str | Path | None = None,
    bundle: str | Path | None = None,
    *,
    render_mode: str | None = None,
    obs: str = "images",
    image_size: int = 64,
    with_prev_probs: bool = False,
    n_paths_per_home: int = 100,
    path_seed: int = 0,
    run_cost: float = 0.0,
    labelling: dict | LabellingRule | None = None,
    cache: str | Path | None = None,
    threads: int = 2,
    render_path: str | Path = "runs/gym/node_labelling.png",
) -> SceneLabelEnv:
    """``SceneLabelEnv`` on the homes under ``homes`` (a home folder or a folder of them; default:
    one small generated home, ``training.gym_defaults``), with the per-view features and
    probabilities of ``bundle``'s classifier (default: the shipped ``models/default``; ONNX
    Runtime, read from ``cache``, default ``runs/cache/arrays``, where an earlier call wrote them).
    ``labelling``: the rule that turns probabilities into a node's label (default: the bundle's)."""
    from scenepolicy.bundle import load_bundle
    from scenepolicy.data.avd import load_homes
    from scenepolicy.training.gym_defaults import env_folders
    from scenepolicy.training.onnx_models import OrtClassifier, home_arrays_for

    homes_dir, bundle_dir, cache_dir = env_folders(homes, bundle, cache)
    b = load_bundle(bundle_dir)
    loaded = load_homes(homes_dir)
    clf = OrtClassifier(b, threads)
    arrays = []
    for home in loaded:
        key = (str(Path(home.root).resolve()), home.files_key(), clf.cache_tag)
        if key not in _ARRAYS:
            _ARRAYS[key] = home_arrays_for(home, clf, None, cache_dir)
        arrays.append(_ARRAYS[key])
    if labelling is None:
        rule = b.labelling
    elif isinstance(labelling, LabellingRule):
        rule = labelling
    else:
        rule = LabellingRule.from_dict(labelling)
    return SceneLabelEnv(loaded, arrays, b.labels, n_paths_per_home=n_paths_per_home, rule=rule, run_cost=run_cost, obs=obs,
                         image_size=image_size, with_prev_probs=with_prev_probs, path_seed=path_seed,
                         render_mode=render_mode, render_path=render_path)

