"""Per-node compute by stage for SRM, the paper-faithful pipeline and the default (gated) bundle,
measured in one run on the same backend (ONNX Runtime, CPU provider) and thread count.

    python bench/node_cost.py [--bundle models/default] [--homes data/gated/test_d10] [--json]

Without ``--homes``: the pipeline's test homes after ``make models``, else one generated test home
(bench/default_homes.py says which, in one stderr line).

1. Every stage's median latency (batch 1) on real frames of the homes: JPEG decode at each
   input size, the classifier backbone and head, the gate backbone and head, the look-around
   head (state built as the service builds it), and the paper's networks: two ResNet-18
   branches concatenated into a linear layer (the policy, on the previous and current frames)
   and a ResNet-18 classifier, fp32 (random weights: the cost of a graph does not depend on them).
2. The decision mix on seeded paths of the homes: the gated policy walks them at the bundle's
   default price (gate passes, policy decisions and classifier runs per node); the faithful
   pipeline classifies ``--faithful-runs-per-node`` of its nodes (default: the paper's own
   headline, acc 0.887 at re 0.40, so 0.355 runs per node).
3. ms per node = the stages' medians times their counts per node. SRM: decode + backbone + head.
   Default: gate decode + gate + decisions x policy head + runs x (decode + backbone + head);
   again with the gate timed right after a classifier call (a small graph that runs after a big
   one finds none of its weights in cache, as at a node after a run), and the share of an SRM
   node that the gate and the policy head take in each case.
   Faithful: decode + two-branch policy + runs x (decode + ResNet-18 classifier).

Prints a table and writes JSON (``--json`` prints the JSON alone instead of the table).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench_main import json_only, run_main  # noqa: E402
from default_homes import add_home_arguments, bench_homes, shown  # noqa: E402
from scenepolicy.errors import UserError  # noqa: E402


def median_ms(fn, reps: int, before=None) -> float:
    """Median of ``reps`` timed calls of ``fn`` after one untimed call. With ``before``, each call
    follows an untimed ``before()``: a stage as a node meets it when another graph ran just before
    (the previous node's classifier run) and left it no cache."""
    fn()
    times = []
    for _ in range(reps):
        if before is not None:
            before()
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1000.0 * float(np.median(times))


def paper_graphs(folder: Path) -> tuple[Path, Path]:
    """The paper's policy (2 x ResNet-18 -> 1024 -> 6) and a ResNet-18 classifier, fp32 ONNX (cached)."""
    import torch

    from scenepolicy.training.onnx_graphs import export_graph
    from scenepolicy.training.backbones.resnet import resnet

    folder.mkdir(parents=True, exist_ok=True)
    pol, clf = folder / "paper_policy_resnet18x2.onnx", folder / "paper_classifier_resnet18.onnx"

    class TwoBranch(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.a, self.b = resnet("resnet18"), resnet("resnet18")
            self.fc = torch.nn.Linear(1024, 6)

        def forward(self, image_prev, image_cur):
            return self.fc(torch.cat([self.a.forward_features(image_prev), self.b.forward_features(image_cur)], 1))

    class Classifier(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.net = resnet("resnet18")
            self.fc = torch.nn.Linear(512, 5)

        def forward(self, image):
            return torch.softmax(self.fc(self.net.forward_features(image)), -1)

    def export_once(module, inputs, input_names, output_names, path: Path) -> None:
        """Written beside its name and renamed into place: a run beside this one never reads half a graph."""
        if path.is_file():
            return
        partial = path.with_name(f".{path.stem}.{os.getpid()}.onnx")
        export_graph(module.eval(), inputs, input_names, output_names, partial)
        partial.replace(path)

    torch.manual_seed(0)
    x = torch.zeros(2, 3, 224, 224)
    export_once(TwoBranch(), [x, x], ["image_prev", "image_cur"], ["q"], pol)
    export_once(Classifier(), [x], ["image"], ["probs"], clf)
    return pol, clf


def decision_mix(bundle, homes_dir: Path, cache: Path, n_paths: int) -> dict:
    from scenepolicy.training.gated import gated_eval as GE
    from scenepolicy.data.avd import load_homes
    from scenepolicy.training.baselines import truth_indices
    from scenepolicy.training.gated.lookaround_env import PathSet
    from scenepolicy.training.onnx_models import OrtClassifier, home_arrays_for
    from scenepolicy.data.paths import generate_paths, home_seed
    from scenepolicy.progress import progress_bar

    homes = load_homes(homes_dir)
    clf = OrtClassifier(bundle, threads=2)
    # the classifier's arrays of every view: minutes the first time on a home, then read from the cache
    with progress_bar(total=sum(len(h.points) for h in homes) * 12, desc=f"classifier arrays ({shown(cache)})", unit="views") as bar:
        arrays = [home_arrays_for(h, clf, None, cache, progress=bar) for h in homes]
    pol = GE.GatedPolicy.from_bundle(bundle, threads=1)
    paths = [generate_paths(h, n_paths, home_seed(0, h.name)) for h in homes]
    ps = PathSet.build(GE.home_arrays(homes, arrays, pol.gate, [truth_indices(h, bundle.labels) for h in homes], cache), paths)
    res = GE.walk_results(pol, ps, paths, pol.default_price, pose=True)
    nodes = [n for per in res for p in per for n in p]
    return {"nodes": len(nodes), "runs_per_node": sum(n.n_classifier_runs for n in nodes) / len(nodes),
            "decisions_per_node": sum(n.policy_runs for n in nodes) / len(nodes), "acc": sum(n.correct for n in nodes) / len(nodes),
            "price": list(pol.default_price), "frames": [(h, n.initial) for h, per in zip(homes, res) for p in per for n in p]}


def measure(args) -> dict:
    """Every stage timed, the decision mix walked, the per-node costs; the report is also written to ``args.out``."""
    from scenepolicy import gated_state as G
    from scenepolicy.bundle import load_bundle
    from scenepolicy.preprocess import InputSpec, IMAGENET_MEAN, IMAGENET_STD, read_array
    from scenepolicy.training.onnx_models import ort_session

    bundle = load_bundle(args.bundle)
    if bundle.policy_kind != "gated":
        raise UserError(f"{args.bundle}: not a gated bundle (policy kind {bundle.policy_kind}); export one with `scenepolicy export gated`")
    homes = bench_homes(args.homes, "bench/node_cost.py", args.cache, arrays=True)
    mix = decision_mix(bundle, homes.folder, homes.cache, args.paths)
    rng = np.random.default_rng(0)
    picks = [mix["frames"][i] for i in rng.choice(len(mix["frames"]), size=min(args.frames, len(mix["frames"])), replace=False)]
    files = [h.image_path(v) for h, v in picks]
    spec, gspec = bundle.input_spec, bundle.gate_spec
    paper_spec = InputSpec(height=224, width=224, mean=IMAGENET_MEAN, std=IMAGENET_STD)
    t = args.threads
    sess = {r: ort_session(bundle.graph_path(r), t) for r in ("backbone", "classifier_head", "gate_backbone", "gate_head", "lookaround_head")}
    pol_path, clf_path = paper_graphs(REPO / "runs" / "bench")
    paper_pol, paper_clf = ort_session(pol_path, t), ort_session(clf_path, t)
    x = np.stack([read_array(f, spec) for f in files])
    xg = np.stack([read_array(f, gspec) for f in files])
    xp = np.stack([read_array(f, paper_spec) for f in files])
    feats = sess["backbone"].run(None, {"image": x[:1]})[0]
    gfeats = sess["gate_backbone"].run(None, {"image": xg[:1]})[0]
    gp = sess["gate_head"].run(None, {"features": gfeats})[0][0]
    i = iter(range(10**9))

    def each(fn):  # a new real frame on every call
        return lambda: fn(next(i) % len(files))

    stages = {
        "decode_classifier": median_ms(each(lambda k: read_array(files[k], spec)), args.frames),
        "decode_gate": median_ms(each(lambda k: read_array(files[k], gspec)), args.frames),
        "decode_paper": median_ms(each(lambda k: read_array(files[k], paper_spec)), args.frames),
        "classifier_backbone": median_ms(each(lambda k: sess["backbone"].run(None, {"image": x[k : k + 1]})), args.frames),
        "classifier_head": median_ms(lambda: sess["classifier_head"].run(None, {"features": feats}), args.frames),
        "gate_backbone": median_ms(each(lambda k: sess["gate_backbone"].run(None, {"image": xg[k : k + 1]})), args.frames),
        "gate_head": median_ms(lambda: sess["gate_head"].run(None, {"features": gfeats}), args.frames),
        "gate_backbone_after_classifier": median_ms(each(lambda k: sess["gate_backbone"].run(None, {"image": xg[k : k + 1]})),
                                                    args.frames, before=lambda: sess["backbone"].run(None, {"image": x[:1]})),
        "policy_head": median_ms(lambda: sess["lookaround_head"].run(None, {"state": G.placeholder_state(gp, parts=bundle.state_parts)}), args.frames),
        "paper_policy_2x_resnet18": median_ms(each(lambda k: paper_pol.run(None, {"image_prev": xp[k : k + 1], "image_cur": xp[(k + 1) % len(xp)][None]})), args.frames),
        "paper_classifier_resnet18": median_ms(each(lambda k: paper_clf.run(None, {"image": xp[k : k + 1]})), args.frames),
    }
    s = stages
    runs, dec = mix["runs_per_node"], mix["decisions_per_node"]
    per_node = {
        "srm": {"decode": s["decode_classifier"], "classifier_backbone": s["classifier_backbone"], "heads": s["classifier_head"]},
        "default": {"decode": s["decode_gate"] + runs * s["decode_classifier"], "gate": s["gate_backbone"] + s["gate_head"],
                    "policy": dec * s["policy_head"], "classifier_backbone": runs * s["classifier_backbone"],
                    "heads": runs * s["classifier_head"]},
        "faithful": {"decode": s["decode_paper"] * (1 + args.faithful_runs_per_node), "policy": s["paper_policy_2x_resnet18"],
                     "classifier_backbone": args.faithful_runs_per_node * s["paper_classifier_resnet18"]},
    }
    # the same, the gate timed as it runs after a classifier run: the bound a node's gate meets in the replay
    per_node["default_gate_after_classifier"] = dict(per_node["default"], gate=s["gate_backbone_after_classifier"] + s["gate_head"])
    compute = {k: sum(v for st, v in parts.items() if st != "decode") for k, parts in per_node.items()}
    total = {k: sum(parts.values()) for k, parts in per_node.items()}
    report = {
        "srm_ms_per_node": compute["srm"], "default_ms_per_node": compute["default"], "faithful_ms_per_node": compute["faithful"],
        "with_decode_ms_per_node": total, "default_over_srm": compute["default"] / compute["srm"],
        "default_gate_after_classifier_over_srm": compute["default_gate_after_classifier"] / compute["srm"],
        "gate_and_policy_share_of_srm": {k: (per_node[k]["gate"] + per_node[k]["policy"]) / compute["srm"]
                                         for k in ("default", "default_gate_after_classifier")},
        "faithful_over_default": compute["faithful"] / compute["default"],
        "runs_per_node": runs, "decisions_per_node": dec, "faithful_runs_per_node": args.faithful_runs_per_node,
        "default_price": mix["price"], "walk_acc": mix["acc"], "nodes_in_mix": mix["nodes"],
        "stages_ms": stages, "per_node_ms": per_node,
        "backend": "onnxruntime CPUExecutionProvider", "threads": t, "bundle": str(args.bundle), "homes": homes.name,
        "machine": {"cpu_count": os.cpu_count(), "processor": platform.processor() or platform.machine(),
                    "load_average": list(os.getloadavg())},
        "note": "ms per node of compute (decode apart: with_decode_ms_per_node adds it); medians of batch-1 calls on real frames",
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1) + "\n")
    return report


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", default="models/default")
    add_home_arguments(ap, cache=True)
    ap.add_argument("--paths", type=int, default=60, help="seeded paths per home for the decision mix (default 60)")
    ap.add_argument("--frames", type=int, default=40, help="real frames per stage timing (default 40)")
    ap.add_argument("--threads", type=int, default=1, help="intra-op threads of every session (default 1)")
    ap.add_argument("--faithful-runs-per-node", type=float, default=0.887 * 0.40,
                    help="classifier runs per node of the paper-faithful pipeline (default: the paper's 0.887 x 0.40)")
    ap.add_argument("--out", default="runs/bench/node_cost.json")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with json_only(args.json):
        report = measure(args)
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    compute = {k: report[f"{k}_ms_per_node"] for k in ("srm", "default", "faithful")}
    total, runs, stages = report["with_decode_ms_per_node"], report["runs_per_node"], report["stages_ms"]
    print(f"node cost on {report['homes']}, {report['threads']} thread(s), load average {report['machine']['load_average'][0]:.2f}:")
    print("| pipeline | compute ms/node | with decode | classifier runs/node |\n|---|---|---|---|")
    print(f"| SRM | {compute['srm']:.2f} | {total['srm']:.2f} | 1.00 |")
    print(f"| paper-faithful (2 x ResNet-18 + ResNet-18, fp32) | {compute['faithful']:.2f} | {total['faithful']:.2f} | {args.faithful_runs_per_node:.2f} |")
    print(f"| default bundle (gated) | {compute['default']:.2f} | {total['default']:.2f} | {runs:.2f} |")
    print(f"default / SRM = {report['default_over_srm']:.2f}; faithful / default = {report['faithful_over_default']:.2f}")
    share = report["gate_and_policy_share_of_srm"]
    print(f"gate + policy head = {share['default']:.3f} of an SRM node; with the gate timed right after a classifier call "
          f"{share['default_gate_after_classifier']:.3f} (default / SRM = {report['default_gate_after_classifier_over_srm']:.2f})")
    print("stages (median ms): " + ", ".join(f"{k} {v:.2f}" for k, v in stages.items()))
    return 0


if __name__ == "__main__":
    run_main(main, __file__)
