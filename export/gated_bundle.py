"""``scenepolicy export gated``: a gated bundle from a classifier bundle, a gate and a look-around policy.

    scenepolicy export gated --classifier-bundle models/default --gate runs/distilled_gate \\
        --policy runs/gated/best.pt --out models/default --version 2.2.0

The classifier's graphs (``backbone``, ``classifier_head``) are copied byte for byte from the
classifier bundle (so its parity and int8 records stay true); the gate's two graphs come from
``scenepolicy train distilled-gate`` (or ``train gate``); the policy head is exported here and checked against torch on
random states within the state's ranges (max |q| difference and greedy-action agreement). The
new manifest says what each graph expects and the policy's state layout and default price; the
provenance continues the classifier bundle's (its steps, parity and int8 figures) with this
command, the gate's and the policy's records.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np

from scenepolicy.errors import UserError

GRAPH_FILES = {"gate_backbone": "gate_backbone.onnx", "gate_head": "gate_head.onnx", "lookaround_head": "lookaround_head.onnx"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--classifier-bundle", required=True, help="bundle whose classifier graphs to reuse (e.g. models/default)")
    p.add_argument("--gate", required=True, help="gate folder (scenepolicy train gate)")
    p.add_argument("--policy", required=True, help="gated policy checkpoint (scenepolicy train gated), or a gated bundle "
                                                   "whose look-around head is kept as it is")
    p.add_argument("--out", required=True, help="bundle folder to write (may be the classifier bundle itself)")
    p.add_argument("--name", default=None, help="bundle name (default: the classifier bundle's)")
    p.add_argument("--version", required=True,
                   help="bundle version, Semantic Versioning (e.g. 2.1.0): what the service reports; raise it for every rebuild")
    p.add_argument("--label-free-policy", default=None,
                   help="a second policy checkpoint whose state has no part per label (train gated --state label_free), "
                        "kept beside --policy as graph lookaround_head_label_free: what `scenepolicy retarget` serves "
                        "with other labels")
    p.add_argument("--n-parity", type=int, default=256, help="policy states checked against torch (default 256)")
    p.add_argument("--max-runs-per-node", type=float, default=None,
                   help="pick the default run price from the checkpoint's validation frontier: the most accurate price "
                        "with at most this many classifier runs per node (default: the price training picked)")


def _parity(net, onnx_path: Path, n_labels: int, parts: tuple[str, ...], n: int, seed: int = 0) -> dict:
    """Torch against ONNX Runtime on random states within the state's ranges."""
    import torch

    from scenepolicy import gated_state as G
    from scenepolicy.training.onnx_models import ort_session

    rng = np.random.default_rng(seed)
    p = rng.dirichlet(np.ones(n_labels), size=(n, 4))
    views = rng.integers(0, G.MAX_VIEWS, n)
    s = G.state_vector(p[:, 0], p[:, 1], p[:, 2], p[:, 3], rng.uniform(0.3, 1, n), views, rng.random((n, 5)) < 0.3,
                       rng.random(n) < 0.1, rng.integers(0, 8, n),
                       G.pose_features(rng.uniform(0, 1, n), rng.uniform(-90, 90, n), rng.uniform(0, 4, n), rng.uniform(-180, 180, n),
                                       rng.random(n) < 0.5), np.stack([rng.uniform(0.03, 0.8, n), rng.uniform(0, 0.05, n)], 1),
                       rng.uniform(0.2, 1, n), parts)
    with torch.no_grad():
        q_t = net(torch.from_numpy(s)).numpy()
    q_o = ort_session(onnx_path, 1).run(None, {"state": s})[0]
    return {"n_states": n, "max_abs_diff": float(np.abs(q_t - q_o).max()),
            "argmax_agreement": float((q_t.argmax(1) == q_o.argmax(1)).mean())}


def _policy(path: str, labels) -> tuple:
    """(net, checkpoint, state parts) of a gated policy checkpoint that this build can serve with ``labels``:
    a label-aware policy only with the labels it was trained on, a label-free one with any."""
    from scenepolicy import gated_state as G
    from scenepolicy.training.gated.train_gated import load_gated_policy

    net, ck = load_gated_policy(path)
    names = tuple(str(n) for n, _ in ck["state_layout"])
    free = G.label_free(names)
    if not free and list(ck["labels"]) != list(labels):
        raise UserError(f"{path}: policy labels {ck['labels']} differ from the classifier bundle's {list(labels)} "
                        "(a label-aware policy serves only its own labels; a label-free one, train gated --state label_free, any)")
    parts = G.known_layout(ck["state_layout"], len(labels) if not free else len(ck["labels"]))
    if parts is None or ck["state_dim"] != G.state_dim(len(labels), parts):
        raise UserError(f"{path}: state layout {ck['state_layout']} is not one this build assembles "
                        f"({G.state_layout(len(labels))}): retrain it")
    return net, ck, parts


def _bundle_policy(b, labels) -> tuple:
    """(None, checkpoint-like record, state parts) of a gated bundle's own look-around policy (``--policy BUNDLE``)."""
    from scenepolicy import gated_state as G

    if b.policy_kind != "gated":
        raise UserError(f"--policy {b.root}: policy kind {b.policy_kind!r}; give a gated bundle or a policy checkpoint")
    parts = b.state_parts
    if not G.label_free(parts) and list(b.labels) != list(labels):
        raise UserError(f"--policy {b.root}: its label-aware policy serves {list(b.labels)}, not {list(labels)}")
    record = ((b.read_provenance().get("training") or {}).get("policy")) or {}
    config = record.get("config") or {"stay_prob": b.labelling.stay_prob}
    return None, {**record, "config": config, "state_dim": b.state_dim, "default_price": list(b.default_price),
                  "state_layout": [list(x) for x in b.manifest.policy.state_layout], "labels": list(b.labels)}, parts


def _policy_record(ck: dict) -> dict:
    return {"seed": ck.get("seed"), "step": ck.get("step"), "config": ck["config"], "val": ck.get("val"),
            "val_frontier": ck.get("val_frontier"), "training_homes": ck.get("training_homes"),
            "validation_homes": ck.get("validation_homes"), "labels": ck.get("labels")}


def run(args: argparse.Namespace) -> int:
    from scenepolicy import gated_state as G
    from scenepolicy.bundle import check_version, load_bundle
    from scenepolicy.export import provenance as P
    from scenepolicy.export.bundle_builder import _prepare_out_dir, _swap_in
    from scenepolicy.training.onnx_graphs import export_lookaround_head

    check_version(args.version)
    src = load_bundle(args.classifier_bundle)
    src_prov = src.read_provenance()
    gate_dir = Path(args.gate)
    gate_info_path = gate_dir / "gate.json"
    gate_files = {"gate_backbone": gate_dir / "gate_backbone.onnx", "gate_head": gate_dir / "gate_head.onnx"}
    if not gate_info_path.is_file() and (gate_dir / "manifest.json").is_file():  # a gated bundle's gate
        gate_bundle = load_bundle(gate_dir)
        if gate_bundle.manifest.gate is None:
            raise UserError(f"--gate {gate_dir}: this bundle has no gate; give a gated bundle or a gate folder")
        gate_record = (gate_bundle.read_provenance().get("training") or {}).get("gate") or {}
        gate_info = {**gate_record, "input": gate_bundle.manifest.gate.input.model_dump(),
                     "from_bundle": f"{gate_bundle.name} {gate_bundle.version}", "labels": list(gate_bundle.labels)}
        gate_files = {role: gate_bundle.graph_path(role) for role in gate_files}
    elif not gate_info_path.is_file():
        raise UserError(f"{gate_dir}: no gate.json (write the gate with `scenepolicy train gate --out {gate_dir}`)")
    else:
        gate_info = json.loads(gate_info_path.read_text())
    if gate_info.get("labels") and list(gate_info["labels"]) != list(src.labels):
        raise UserError(f"--gate {gate_dir}: its labels {gate_info['labels']} differ from the classifier bundle's {list(src.labels)}")
    policy_bundle = load_bundle(args.policy) if (Path(args.policy) / "manifest.json").is_file() else None
    net, ck, parts = _policy(args.policy, src.labels) if policy_bundle is None else _bundle_policy(policy_bundle, src.labels)
    alt = None
    if getattr(args, "label_free_policy", None):
        alt = _policy(args.label_free_policy, src.labels)
        if not G.label_free(alt[2]):
            raise UserError(f"--label-free-policy {args.label_free_policy}: its state has a part per label "
                            f"({[n for n in alt[2] if n not in G.LABEL_FREE_PARTS]}); train it with --state label_free")
    price = [float(v) for v in ck["default_price"]]
    if args.max_runs_per_node is not None:
        from scenepolicy.training.gated.train_gated import pick_default_price

        if not ck.get("val_frontier"):
            raise UserError(f"{args.policy}: no validation frontier in the checkpoint (use the best.pt that train gated writes)")
        price[0] = pick_default_price(ck["val_frontier"], args.max_runs_per_node)
    out = Path(args.out)
    _prepare_out_dir(out)
    parent = out.parent if out.parent.exists() else Path(".")
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.build-", dir=parent))
    try:
        for role in ("backbone", "classifier_head"):
            shutil.copy2(src.graph_path(role), tmp / src.graph(role).file)
        shutil.copy2(gate_files["gate_backbone"], tmp / GRAPH_FILES["gate_backbone"])
        shutil.copy2(gate_files["gate_head"], tmp / GRAPH_FILES["gate_head"])
        if policy_bundle is not None:  # kept as that bundle exported and checked it
            shutil.copy2(policy_bundle.graph_path("lookaround_head"), tmp / GRAPH_FILES["lookaround_head"])
            head = argparse.Namespace(exporter=f"copied from {policy_bundle.name} {policy_bundle.version}", fallback_reason=None)
            parity = (policy_bundle.read_provenance().get("parity") or {}).get("lookaround_head") or {"max_abs_diff": 0.0,
                                                                                                     "argmax_agreement": 1.0}
        else:
            head = export_lookaround_head(net, ck["state_dim"], tmp / GRAPH_FILES["lookaround_head"])
            parity = _parity(net, tmp / GRAPH_FILES["lookaround_head"], len(src.labels), parts, args.n_parity)
        if parity["max_abs_diff"] > 1e-3 or parity["argmax_agreement"] < 0.99:
            raise UserError(f"{args.policy}: the exported policy head disagrees with torch ({parity}); not writing {out}")
        graphs = {role: {"file": src.graph(role).file, "precision": src.graph(role).precision}
                  for role in ("backbone", "classifier_head")}
        graphs.update({role: {"file": f, "precision": "fp32"} for role, f in GRAPH_FILES.items()})
        alt_policy = alt_parity = None
        if alt is not None:
            a_net, a_ck, a_parts = alt
            export_lookaround_head(a_net, a_ck["state_dim"], tmp / "lookaround_head_label_free.onnx")
            alt_parity = _parity(a_net, tmp / "lookaround_head_label_free.onnx", len(src.labels), a_parts, args.n_parity)
            if alt_parity["max_abs_diff"] > 1e-3 or alt_parity["argmax_agreement"] < 0.99:
                raise UserError(f"{args.label_free_policy}: the exported policy head disagrees with torch ({alt_parity}); not writing {out}")
            graphs["lookaround_head_label_free"] = {"file": "lookaround_head_label_free.onnx", "precision": "fp32"}
            a_price = [float(v) for v in a_ck["default_price"]]
            alt_policy = {"name": "label_free", "state_dim": a_ck["state_dim"], "state_layout": [list(x) for x in a_ck["state_layout"]],
                          "default_price": {"run": a_price[0], "turn": a_price[1]}}
        manifest = {
            "name": args.name or src.name, "version": args.version, "labels": list(src.labels),
            "input": src.manifest.input.model_dump(), "gate": {"input": gate_info["input"]},
            "policy": {"kind": "gated", "name": "label_free" if G.label_free(parts) else "label_aware",
                       "state_dim": ck["state_dim"], "state_layout": [list(x) for x in ck["state_layout"]],
                       "max_views": G.MAX_VIEWS, "default_price": {"run": price[0], "turn": price[1]},
                       **({"label_free": alt_policy} if alt_policy else {})},
            "labelling": {"kind": "bayes", "stay_prob": float(ck["config"]["stay_prob"])},
            "precision": src.precision, "graphs": graphs,
        }
        src_training = src_prov.get("training") or {}
        training = P.relative(P.jsonable({
            "classifier": src_training.get("classifier"),
            "gate": gate_info,
            "policy": _policy_record(ck),
            **({"label_free_policy": _policy_record(alt[1])} if alt else {}),
        }))
        networks, data = P.describe(manifest, training)
        src_parity = src_prov.get("parity") or {}
        if src.policy_kind == "gated":  # rebuilt from a gated bundle: its classifier's record, not its policy head's
            src_parity = src_parity.get("classifier") or {}
        provenance = {
            "created": P.now(),
            "steps": list(src_prov.get("steps") or []) + [P.step(P.command_line("scenepolicy export gated", args),
                                                                      out_dir=out)],
            "networks": networks,
            "data": data,
            "sources": P.relative({**(src_prov.get("sources") or {}), "classifier_bundle": f"{args.classifier_bundle} "
                                   f"({src.name} {src.version})", "gate": args.gate, "policy_checkpoint": args.policy}),
            "graphs": {**{r: {**(src_prov.get("graphs") or {}).get(r, {}), "copied_from": f"{src.name} {src.version}"}
                          for r in ("backbone", "classifier_head")},
                       "gate_backbone": {"copied_from": "the gate folder (scenepolicy train gate)"},
                       "gate_head": {"copied_from": "the gate folder (scenepolicy train gate)"},
                       "lookaround_head": {k: v for k, v in (("exporter", head.exporter),
                                                             ("fallback_reason", head.fallback_reason)) if v},
                       **({"lookaround_head_label_free": {"checkpoint": args.label_free_policy}} if alt else {})},
            "parity": {"passed": bool(src_parity.get("passed")), "classifier": src_parity, "lookaround_head": parity,
                       **({"lookaround_head_label_free": alt_parity} if alt_parity else {})},
            "quantization": src_prov.get("quantization"),
            "training": training,
            "exported_with": P.tool_versions(),
        }
        P.write_bundle_files(tmp, manifest, provenance)
        load_bundle(tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _swap_in(tmp, out)
    sizes = {f.name: round(f.stat().st_size / 1e6, 2) for f in sorted(out.iterdir()) if f.suffix == ".onnx"}
    print(f"wrote {out}: graphs {sizes} MB; policy head parity {parity}")
    return 0
