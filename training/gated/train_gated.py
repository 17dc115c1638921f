"""Train the gated look-around policy (``scenepolicy train gated``): one model for every price.

The algorithm, top to bottom (every hyperparameter is a field of ``GatedConfig``, and every
field is a flag with its default shown in ``--help``):

1. Per-view arrays of the training and validation homes: the classifier's probabilities (the
   bundle's own graphs, cached) and the gate's features and scene probabilities.
2. Seeded paths of every home. ``n_envs`` walkers (``training.gated.lookaround_env.LookAround``) each
   walk a random path at a random price (per classifier run, log-uniform in ``run_price``; per
   30 degrees turned, uniform in ``turn_price``), with the pose hidden on ``pose_absent`` of them.
3. Each step, for every walker, the outcome of all six actions is computed offline (reward, next
   state, whether the node ended): the known outcomes are the targets, so no action's value is
   left to chance exploration. The walkers then move on by an epsilon-greedy action.
4. Double-DQN targets on those outcomes: ``r + disc * Q_target(s', argmax_a' Q(s', a'))`` with
   ``disc = gamma`` when the node ended (a classifier run also pays for the next nodes' beliefs)
   and 1 inside a node; Huber loss on the allowed actions; Adam, its learning rate falling
   linearly from ``lr`` to ``lr_final``; target copy every ``target_update`` steps.
5. Every ``eval_every`` steps: a greedy walk of the validation paths at ``val_prices`` (pose
   present and absent); the checkpoint with the best mean return per node is kept.
6. Over ``seeds``: the best seed by that return is ``best.pt``. Every seed's checkpoint carries
   its validation frontier and its own default price: the one of ``price_grid`` with the
   highest validation accuracy among those with at most ``max_runs_per_node`` classifier runs
   per node (seeds differ in how many runs a price buys; the evaluation runs each at its own).
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from scenepolicy import gated_state as G
from scenepolicy.errors import UserError
from scenepolicy.training.config_flags import add_config_flags, config_from_args, option
from scenepolicy.training.gated.lookaround_env import HomeArrays, LookAround, PathSet, walk_all, walk_metrics


@dataclass
class GatedConfig:
    """Every field is a flag of ``scenepolicy train gated`` (training/config_flags.py)."""

    seeds: str = option("1,2,3,4,5", "training seeds, comma-separated: one policy each, the best is best.pt")
    steps: int = option(6000, "gradient steps per seed")
    n_envs: int = option(256, "walkers stepped together")
    batch: int = option(256, "replay batch size")
    lr: float = option(1e-3, "Adam learning rate")
    lr_final: float = option(1e-4, "learning rate at the last step, reached linearly from lr")
    gamma: float = option(0.9, "discount per node")
    target_update: int = option(200, "copy the online network into the target network every N steps")
    eps_start: float = option(1.0, "epsilon at the first step")
    eps_end: float = option(0.05, "epsilon after the decay")
    eps_fraction: float = option(0.5, "fraction of the steps over which epsilon decays linearly")
    buffer: int = option(200_000, "replay buffer size (decisions)")
    hidden: int = option(128, "hidden units of each of the Q-network's two layers")
    run_price_min: float = option(0.01, "smallest training price per classifier run (drawn log-uniform)")
    run_price_max: float = option(0.8, "largest training price per classifier run")
    turn_price_max: float = option(0.05, "largest training price per 30 degrees turned (drawn uniform from 0)")
    pose_absent: float = option(0.5, "share of the walkers that walk without the pose")
    stay_prob: float = option(0.95, "Bayes transition stay probability of the belief")
    paths_per_home: int = option(300, "training paths per training home")
    val_paths_per_home: int = option(150, "validation paths per validation home")
    min_nodes: int = option(4, "nodes of the shortest path")
    max_nodes: int = option(12, "nodes of the longest path")
    path_seed: int = option(1000, "seed of the training paths")
    val_path_seed: int = option(2000, "seed of the validation paths")
    eval_every: int = option(250, "validate (and keep the best checkpoint) every N steps")
    val_prices: str = option("0.1,0.25,0.5", "run prices of the validation walks, comma-separated")
    turn_price: float = option(0.02, "the turn price of validation and of the default price")
    price_grid: str = option("0.02,0.05,0.08,0.1,0.12,0.15,0.18,0.2,0.22,0.25,0.28,0.3,0.33,0.35,0.4,0.5,0.6,0.8",
                             "run prices of the validation frontier the default price is picked from")
    max_runs_per_node: float = option(0.44, "the default price: the best validation accuracy within this many classifier runs per "
                                            "node (0.44: the gate and the head cost 0.14-0.17 of a run after a classifier run, so a node costs about 0.6 of SRM's)")
    run_similarity: bool = option(True, "give the policy the gate similarity to the last classified node's frame "
                                        "(off: the 2.0.0 bundle's state, without it)")
    state: str = option("label_aware", "the state's layout: label_aware (one value per label: the 2.x bundles') or label_free "
                                       "(sorted top-k, agreements, entropies: one policy for any label set)")
    threads: int = option(1, "torch CPU threads")


def state_parts(cfg: GatedConfig) -> tuple[str, ...]:
    """The state layout the policy is trained on (``scenepolicy.gated_state``)."""
    if cfg.state == "label_free":
        if not cfg.run_similarity:
            raise UserError("--state label_free reads run_similarity: drop --no-run-similarity")
        return G.LABEL_FREE_PARTS
    if cfg.state != "label_aware":
        raise UserError(f"--state {cfg.state}: use label_aware or label_free")
    return G.KNOWN_LAYOUTS[0] if cfg.run_similarity else G.KNOWN_LAYOUTS[1]


def _floats(text: str) -> list[float]:
    return [float(x) for x in str(text).split(",") if x.strip()]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, nargs="+", help="training home folder(s)")
    p.add_argument("--val", required=True, help="validation homes (checkpoint selection and the default price)")
    p.add_argument("--bundle", required=True, help="bundle whose classifier labels the views (e.g. models/default)")
    p.add_argument("--gate", required=True, help="gate folder written by `scenepolicy train gate`")
    p.add_argument("--cache", default="runs/arrays", help="per-view array cache (default runs/arrays)")
    p.add_argument("--out", required=True, help="output folder")
    add_config_flags(p, GatedConfig)


class QNet(torch.nn.Module):
    def __init__(self, state_dim: int, hidden: int):
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(state_dim, hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, hidden),
                                       torch.nn.ReLU(), torch.nn.Linear(hidden, 6))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.net(state)


def q_fn(net: QNet):
    def fn(s: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return net(torch.from_numpy(s)).numpy()
    return fn


def load_home_arrays(folders, bundle_dir: str, gate_dir: str, cache: str) -> list[HomeArrays]:
    from scenepolicy.bundle import load_bundle
    from scenepolicy.data.avd import load_homes
    from scenepolicy.training.baselines import truth_indices
    from scenepolicy.training.gated.gate import home_gate_features, load_gate
    from scenepolicy.training.onnx_models import OrtClassifier, home_arrays_for

    bundle = load_bundle(bundle_dir)
    clf = OrtClassifier(bundle, threads=2)
    gate = load_gate(gate_dir, threads=2)
    out = []
    for folder in folders:
        for h in load_homes(folder):
            t0 = time.perf_counter()
            a = home_arrays_for(h, clf, None, cache)
            gf = home_gate_features(h, gate, cache)
            print(f"arrays of {folder}/{h.name}: {time.perf_counter() - t0:.0f} s", flush=True)
            out.append(HomeArrays(h, np.nan_to_num(a.probs, nan=1.0 / a.probs.shape[1]), gate.probs(np.nan_to_num(gf)),
                                  np.nan_to_num(gf), truth_indices(h, bundle.labels)))
    return out


def path_set(homes: list[HomeArrays], n: int, seed: int, cfg: GatedConfig) -> PathSet:
    from scenepolicy.data.paths import generate_paths, home_seed

    return PathSet.build(homes, [generate_paths(h.home, n, home_seed(seed, h.home.name), cfg.min_nodes, cfg.max_nodes) for h in homes])


def validate(net: QNet, val: PathSet, cfg: GatedConfig) -> dict:
    """Greedy walks of the validation paths at each validation price, pose present and absent."""
    rows = {}
    for c in _floats(cfg.val_prices):
        for present in (True, False):
            w, _ = walk_all(val, q_fn(net), (c, cfg.turn_price), present, cfg.stay_prob, record=True, parts=state_parts(cfg))
            m = walk_metrics(w)
            rows[f"{c:g}/{'pose' if present else 'no_pose'}"] = {**m, "return": m["acc"] - c * m["runs_per_node"]}
    return {"score": float(np.mean([r["return"] for r in rows.values()])), "rows": rows}


def train_seed(seed: int, train: PathSet, val: PathSet, cfg: GatedConfig, log) -> dict:
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    parts = state_parts(cfg)
    dim = G.state_dim(train.n_labels, parts)
    net = QNet(dim, cfg.hidden)
    target = copy.deepcopy(net)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    lo, hi = np.log(cfg.run_price_min), np.log(cfg.run_price_max)

    def draw(n):
        price = np.stack([np.exp(rng.uniform(lo, hi, n)), rng.uniform(0, cfg.turn_price_max, n)], 1)
        return rng.integers(0, len(train.length), n), price, rng.random(n) >= cfg.pose_absent

    env = LookAround(train, *draw(cfg.n_envs), cfg.stay_prob, parts=parts)
    cap, n_stored, head = cfg.buffer, 0, 0
    buf_s = np.zeros((cap, dim), np.float32)
    buf_m = np.zeros((cap, 6), bool)
    buf_r = np.zeros((cap, 6), np.float32)
    buf_s2 = np.zeros((cap, 6, dim), np.float32)
    buf_m2 = np.zeros((cap, 6, 6), bool)
    buf_d = np.zeros((cap, 6), np.float32)
    best = {"score": -np.inf}
    curve, reward_sum, reward_n = [], 0.0, 0
    t0 = time.perf_counter()
    for step in range(1, cfg.steps + 1):
        s, m = env.state(), env.mask()
        live = ~env.done
        outs = []
        for a in range(6):  # every action's outcome, known offline
            c = env.clone()
            r, ended = c.step(np.full(cfg.n_envs, a))
            outs.append((r, c.state(), c.mask(), np.where(ended, cfg.gamma, 1.0) * (~c.done)))
        idx = (head + np.arange(live.sum())) % cap
        buf_s[idx], buf_m[idx] = s[live], m[live]
        buf_r[idx] = np.stack([o[0][live] for o in outs], 1)
        buf_s2[idx] = np.stack([o[1][live] for o in outs], 1)
        buf_m2[idx] = np.stack([o[2][live] for o in outs], 1)
        buf_d[idx] = np.stack([o[3][live] for o in outs], 1)
        head, n_stored = (head + live.sum()) % cap, min(cap, n_stored + live.sum())
        eps = cfg.eps_end + (cfg.eps_start - cfg.eps_end) * max(0.0, 1 - step / (cfg.eps_fraction * cfg.steps))
        greedy = G.masked_greedy(q_fn(net)(s), m)
        rand = np.array([rng.choice(np.nonzero(row)[0]) for row in m])
        a = np.where(rng.random(cfg.n_envs) < eps, rand, greedy)
        r, _ = env.step(a)
        reward_sum, reward_n = reward_sum + float(r[live].sum()), reward_n + int(live.sum())
        if env.done.any():  # finished walkers start new paths at new prices
            d = np.nonzero(env.done)[0]
            fresh = LookAround(train, *draw(len(d)), cfg.stay_prob, parts=parts)
            for k, v in fresh.__dict__.items():
                if isinstance(v, np.ndarray):
                    getattr(env, k)[d] = v
        if n_stored >= cfg.batch:
            j = rng.integers(0, n_stored, cfg.batch)
            st, s2 = torch.from_numpy(buf_s[j]), torch.from_numpy(buf_s2[j].reshape(-1, dim))
            with torch.no_grad():
                m2 = torch.from_numpy(buf_m2[j].reshape(-1, 6))
                a2 = net(s2).masked_fill(~m2, -1e9).argmax(1, keepdim=True)
                v2 = target(s2).gather(1, a2).squeeze(1).view(cfg.batch, 6)
                y = torch.from_numpy(buf_r[j]) + torch.from_numpy(buf_d[j]) * v2
            mask = torch.from_numpy(buf_m[j])
            loss = (torch.nn.functional.smooth_l1_loss(net(st), y, reduction="none") * mask).sum() / mask.sum()
            for group in opt.param_groups:  # linear from lr to lr_final over the steps
                group["lr"] = cfg.lr + (cfg.lr_final - cfg.lr) * (step - 1) / max(1, cfg.steps - 1)
            opt.zero_grad()
            loss.backward()
            opt.step()
        if step % cfg.target_update == 0:
            target.load_state_dict(net.state_dict())
        if step % 100 == 0:
            curve.append({"step": step, "reward_per_decision": reward_sum / max(1, reward_n), "eps": eps})
            reward_sum, reward_n = 0.0, 0
        if step % cfg.eval_every == 0 or step == cfg.steps:
            v = validate(net, val, cfg)
            if v["score"] > best["score"]:
                best = {"score": v["score"], "step": step, "val": v["rows"], "state_dict": copy.deepcopy(net.state_dict())}
            if curve:
                curve[-1]["val_score"] = v["score"]
            log(f"seed {seed} step {step}/{cfg.steps}: val return/node {v['score']:.4f} (best {best['score']:.4f} at "
                f"{best['step']}), {time.perf_counter() - t0:.0f} s")
    best["seconds"] = time.perf_counter() - t0
    best["curve"] = curve
    return best


def frontier_on(net: QNet, val: PathSet, cfg: GatedConfig) -> list[dict]:
    rows = []
    for c in _floats(cfg.price_grid):
        w, _ = walk_all(val, q_fn(net), (c, cfg.turn_price), True, cfg.stay_prob, record=True, parts=state_parts(cfg))
        rows.append({"run_price": c, **walk_metrics(w)})
    return rows


def pick_default_price(rows: list[dict], max_runs: float) -> float:
    ok = [r for r in rows if r["runs_per_node"] <= max_runs]
    if not ok:
        return max(rows, key=lambda r: r["run_price"])["run_price"]
    return max(ok, key=lambda r: (r["acc"], r["run_price"]))["run_price"]


def save_policy(path: Path, net: QNet, cfg: GatedConfig, labels, extra: dict) -> None:
    parts = state_parts(cfg)
    torch.save({"kind": "gated_policy", "config": asdict(cfg), "state_dim": G.state_dim(len(labels), parts), "labels": list(labels),
                "state_layout": G.state_layout(len(labels), parts), "hidden": cfg.hidden, "state_dict": net.state_dict(), **extra},
               path)


def load_gated_policy(path: str | Path) -> tuple[QNet, dict]:
    ck = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(ck, dict) or ck.get("kind") != "gated_policy":
        raise UserError(f"{path}: not a gated policy checkpoint (write one with `scenepolicy train gated`)")
    net = QNet(ck["state_dim"], ck["hidden"])
    net.load_state_dict(ck["state_dict"])
    return net.eval(), ck


def plot_curves(runs: dict[int, dict], png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    for seed, r in runs.items():
        xs = [c["step"] for c in r["curve"]]
        a1.plot(xs, [c["reward_per_decision"] for c in r["curve"]], label=f"seed {seed}", lw=1)
        v = [(c["step"], c["val_score"]) for c in r["curve"] if "val_score" in c]
        a2.plot([x for x, _ in v], [y for _, y in v], marker=".", label=f"seed {seed}", lw=1)
    a1.set(title="Training: mean reward per decision (per 100 steps)", xlabel="gradient step", ylabel="reward")
    a2.set(title="Validation: return per node (acc - price x runs)", xlabel="gradient step", ylabel="return per node")
    for a in (a1, a2):
        a.legend(fontsize=7)
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(GatedConfig, args)
    torch.set_num_threads(cfg.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log = lambda msg: print(msg, flush=True)  # noqa: E731
    t0 = time.perf_counter()
    train_homes = load_home_arrays(args.data, args.bundle, args.gate, args.cache)
    val_homes = load_home_arrays([args.val], args.bundle, args.gate, args.cache)
    names = [h.home.name + str(h.home.root) for h in train_homes]
    if {str(h.home.root) for h in val_homes} & {str(h.home.root) for h in train_homes}:
        raise UserError(f"--val {args.val}: validation homes are also training homes")
    train = path_set(train_homes, cfg.paths_per_home, cfg.path_seed, cfg)
    val = path_set(val_homes, cfg.val_paths_per_home, cfg.val_path_seed, cfg)
    log(f"arrays of {len(names)} training and {len(val_homes)} validation homes in {time.perf_counter() - t0:.0f} s; "
        f"{len(train.length)} training paths ({int(train.length.sum())} nodes), {len(val.length)} validation paths")
    labels = json.loads((Path(args.bundle) / "manifest.json").read_text())["labels"]
    runs, nets = {}, {}
    for seed in (int(s) for s in cfg.seeds.split(",")):
        r = train_seed(seed, train, val, cfg, log)
        net = QNet(G.state_dim(train.n_labels, state_parts(cfg)), cfg.hidden)
        net.load_state_dict(r["state_dict"])
        r["grid"] = frontier_on(net, val, cfg)
        r["price"] = pick_default_price(r["grid"], cfg.max_runs_per_node)
        (out / f"seed_{seed}").mkdir(exist_ok=True)
        save_policy(out / f"seed_{seed}" / "best.pt", net, cfg, labels,
                    {"seed": seed, "step": r["step"], "val": r["val"], "val_frontier": r["grid"],
                     "default_price": [r["price"], cfg.turn_price]})
        runs[seed], nets[seed] = r, net
    best_seed = max(runs, key=lambda s: runs[s]["score"])
    net = nets[best_seed]
    grid, price = runs[best_seed]["grid"], runs[best_seed]["price"]
    extra = {"seed": best_seed, "step": runs[best_seed]["step"], "val": runs[best_seed]["val"], "val_frontier": grid,
             "default_price": [price, cfg.turn_price], "training_homes": [str(h.home.root) for h in train_homes],
             "validation_homes": [str(h.home.root) for h in val_homes], "bundle": str(args.bundle), "gate": str(args.gate)}
    save_policy(out / "best.pt", net, cfg, labels, extra)
    plot_curves(runs, out / "training_curves.png")
    summary = {"config": asdict(cfg), "best_seed": best_seed, "default_price": [price, cfg.turn_price],
               "seeds": {s: {"score": r["score"], "step": r["step"], "seconds": r["seconds"], "val": r["val"],
                             "default_price": [r["price"], cfg.turn_price]} for s, r in runs.items()},
               "val_frontier": grid, "seconds": time.perf_counter() - t0}
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    for s, r in runs.items():
        log(f"seed {s}: val return/node {r['score']:.4f} at step {r['step']} ({r['seconds']:.0f} s); default run price {r['price']:g}")
    for g in grid:
        log(f"val, run price {g['run_price']:g}: acc {g['acc']:.3f} runs/node {g['runs_per_node']:.3f} re {g['re']:.3f}")
    log(f"best seed {best_seed}; default run price {price:g} (best val acc with <= {cfg.max_runs_per_node} runs/node); {time.perf_counter() - t0:.0f} s")
    return 0
