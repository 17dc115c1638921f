"""Export of random-weight models through the real exporter: round trip with parity (both policy
kinds, fp32 and int8), the checks that must refuse a bad export, and the CLI."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import requires

torch = requires.module("torch", requires.TRAIN_EXTRA)
requires.module("onnxscript", requires.TRAIN_EXTRA)
ort = requires.module("onnxruntime", requires.TRAIN_EXTRA)
onnx = requires.module("onnx", requires.TRAIN_EXTRA)

from scenepolicy.export.bundle_builder import build_bundle, quantize_bundle  # noqa: E402
from scenepolicy.export.parity import ParityError, check_parity, load_image_set  # noqa: E402
from scenepolicy.export.tiny_bundle import synthetic_frames, tiny_models  # noqa: E402
from scenepolicy.onnx_session import open_session as ort_session  # noqa: E402
from scenepolicy.actions import DEFAULT_LABELS, N_ACTIONS  # noqa: E402
from scenepolicy.bundle import load_bundle  # noqa: E402
from scenepolicy.cli import main as cli_main  # noqa: E402
from scenepolicy.errors import UserError  # noqa: E402
from scenepolicy.labelling import LabellingRule  # noqa: E402

SIZE = 32
C = len(DEFAULT_LABELS)

CASES = {
    "shared_fp32": dict(kind="shared_backbone", uses_prev_probs=False, int8=False),
    "shared_int8": dict(kind="shared_backbone", uses_prev_probs=False, int8=True),
    "two_fp32": dict(kind="two_input", uses_prev_probs=True, int8=False),
    "two_int8": dict(kind="two_input", uses_prev_probs=True, int8=True),
}


@pytest.fixture(scope="module")
def fp32_bundles(tmp_path_factory):
    """One real export per policy kind (the int8 cases quantise these, as ``--int8`` does)."""
    out = {}
    for kind, probs in (("shared_backbone", False), ("two_input", True)):
        cls, pol = tiny_models(kind, DEFAULT_LABELS, SIZE, 0, probs, LabellingRule("overwrite"))
        root = build_bundle(
            cls,
            pol,
            tmp_path_factory.mktemp(kind) / "bundle",
            parity_images=synthetic_frames(16, SIZE, seed=12),
            training_info={"data": "synthetic", "seed": 0, "config": {"path": Path("/x"), "lr": np.float32(0.5)}},
            evaluation={"acc": 0.5},
            name="t",
            version="1.0.0",
        )
        out[kind] = (cls, pol, root)
    return out


@pytest.fixture(scope="module")
def bundles(fp32_bundles, tmp_path_factory):
    """``get(case) -> (case, classifier, policy, Bundle)``; int8 bundles made once, on first use."""
    made = {}

    def get(name):
        if name not in made:
            case = CASES[name]
            cls, pol, root = fp32_bundles[case["kind"]]
            if case["int8"]:
                root = quantize_bundle(root, tmp_path_factory.mktemp(name) / "bundle", synthetic_frames(32, SIZE, seed=11),
                                       held_out_images=synthetic_frames(16, SIZE, seed=12))
            made[name] = (case, cls, pol, load_bundle(root))
        return made[name]

    return get


@pytest.fixture(params=list(CASES))
def built(request, bundles):
    return bundles(request.param)


def _torch_chain(cls, pol, case, prev, cur, prev_probs):
    with torch.no_grad():
        t = torch.from_numpy
        f_cur = cls.backbone(t(cur))
        probs = torch.softmax(cls.head(f_cur), -1)
        pp = t(prev_probs) if case["uses_prev_probs"] else None
        if case["kind"] == "shared_backbone":
            q = pol.head(cls.backbone(t(prev)), f_cur, pp)
        else:
            q = pol(t(prev), t(cur), pp)
    return f_cur.numpy(), probs.numpy(), q.numpy()


def _ort_chain(b, case, prev, cur, prev_probs):
    bb, head = ort_session(b.graph_path("backbone")), ort_session(b.graph_path("classifier_head"))
    f_cur = bb.run(["features"], {"image": cur})[0]
    probs = head.run(["probs"], {"features": f_cur})[0]
    extra = {"prev_probs": prev_probs} if case["uses_prev_probs"] else {}
    if case["kind"] == "shared_backbone":
        pol = ort_session(b.graph_path("policy_head"))
        q = pol.run(["q"], {"f_prev": bb.run(["features"], {"image": prev})[0], "f_cur": f_cur, **extra})[0]
    else:
        pol = ort_session(b.graph_path("policy"))
        q = pol.run(["q"], {"image_prev": prev, "image_cur": cur, **extra})[0]
    return f_cur, probs, q


@pytest.mark.parametrize("batch", [1, 5])
def test_round_trip_matches_torch(built, batch):
    """Fresh frames (not the parity ones), batch 1 and 5: the bundle computes what torch does."""
    case, cls, pol, b = built
    frames = synthetic_frames(2 * batch, SIZE, seed=99 + batch)
    prev, cur = frames[:batch], frames[batch:]
    prev_probs = np.full((batch, C), 1.0 / C, np.float32)
    tf, tp, tq = _torch_chain(cls, pol, case, prev, cur, prev_probs)
    of, op, oq = _ort_chain(b, case, prev, cur, prev_probs)
    assert op.shape == (batch, C) and oq.shape == (batch, N_ACTIONS)
    np.testing.assert_allclose(op.sum(-1), 1.0, atol=1e-5)
    if not case["int8"]:
        np.testing.assert_allclose(of, tf, atol=1e-4)
        np.testing.assert_allclose(op, tp, atol=1e-5)
        np.testing.assert_allclose(oq, tq, atol=1e-4)
    else:
        cos = (of * tf).sum(-1) / (np.linalg.norm(of, axis=-1) * np.linalg.norm(tf, axis=-1))
        assert cos.min() > 0.99
        np.testing.assert_allclose(op, tp, atol=0.02)
        np.testing.assert_allclose(oq, tq, atol=0.05)


def test_manifest_says_what_the_service_needs_and_provenance_the_rest(built):
    case, cls, pol, b = built
    m, prov = b.manifest, b.read_provenance()
    assert (m.name, m.version) == ("t", "1.0.0") and prov["bundle"] == {"name": "t", "version": "1.0.0"}
    assert m.precision == ("int8" if case["int8"] else "fp32")
    assert all(g.opset == 18 for g in m.graphs.values())
    assert all(prov["graphs"][r]["exporter"] == "dynamo" for r in m.graphs)
    assert m.policy.kind == case["kind"] and b.uses_prev_probs == case["uses_prev_probs"]
    img = ["image_prev", "image_cur"] if case["kind"] == "two_input" else ["f_prev", "f_cur"]
    assert list(b.policy_inputs) == img + (["prev_probs"] if case["uses_prev_probs"] else [])
    assert m.input.height == SIZE and m.input.color_order == "RGB" and m.input.mean == (127.0,) * 3
    assert m.labelling.model_dump() == {"kind": "overwrite", "stay_prob": 0.9}
    assert b.graph("backbone").outputs["features"].shape == ["N", 16]
    assert prov["training"]["config"] == {"path": os.path.relpath("/x"), "lr": 0.5}  # paths stored relative
    assert prov["training"]["policy"] == {"variant": pol.variant}
    assert prov["steps"][0]["via"] == "scenepolicy.export.bundle_builder.build_bundle" and prov["steps"][0]["git_commit"]
    assert prov["evaluation"] == {"acc": 0.5}
    par = prov["parity"]
    assert par["passed"] and par["n_images"] == 16
    for key in ("features", "probs", "q"):
        assert par["outputs"][key]["max_abs_diff"] < 1e-4
    assert par["outputs"]["probs"]["argmax_agreement"] == 1.0
    expected_roles = {"backbone", "classifier_head", "policy_head" if case["kind"] == "shared_backbone" else "policy"}
    assert set(b.roles) == expected_roles
    assert sorted(p.name for p in b.root.iterdir()) == sorted([g.file for g in m.graphs.values()] +
                                                              ["manifest.json", "provenance.json", "NOTICE"])
    for role, g in m.graphs.items():
        model = onnx.load(str(b.graph_path(role)))
        assert [i.name for i in model.graph.input] == list(g.inputs)
        assert all(t.dtype == "float32" for t in (*g.inputs.values(), *g.outputs.values()))
        assert model.graph.input[0].type.tensor_type.shape.dim[0].dim_param == "N"
        assert not (b.root / (g.file + ".data")).exists()


@pytest.mark.parametrize("name", ["shared_int8", "two_int8"])
def test_int8_quantises_convolutions_but_keeps_pooling_and_heads_float(bundles, name):
    case, cls, pol, b = bundles(name)
    m, prov = b.manifest, b.read_provenance()
    quantised = {"backbone", "policy"} if case["kind"] == "two_input" else {"backbone"}
    assert {r for r, g in m.graphs.items() if g.precision == "int8"} == quantised
    for role in quantised:
        model = onnx.load(str(b.graph_path(role)))
        ops = [n.op_type for n in model.graph.node]
        assert "QuantizeLinear" in ops and "DequantizeLinear" in ops
        producers = {o: n for n in model.graph.node for o in n.output}
        consumers = {}
        for n in model.graph.node:
            for i in n.input:
                consumers.setdefault(i, []).append(n.op_type)
        pools = [n for n in model.graph.node if n.op_type == "ReduceMean"]
        assert pools
        for p in pools:
            assert producers[p.input[0]].op_type == "DequantizeLinear"  # float input
            assert "QuantizeLinear" not in consumers.get(p.output[0], [])  # float output
        if role == "policy":  # the Gemm head after pooling stays float: no int8 weights feed it
            gemms = [n for n in model.graph.node if n.op_type == "Gemm"]
            assert gemms and all(producers.get(n.input[1]) is None for n in gemms)
    for role in set(m.graphs) - quantised:
        ops = {n.op_type for n in onnx.load(str(b.graph_path(role))).graph.node}
        assert "QuantizeLinear" not in ops
    agreement = prov["quantization"]["agreement"]
    assert agreement["features_cosine_mean"] > 0.99 and agreement["n_images"] == 16
    assert 0.0 <= agreement["label_agreement"] <= 1.0 and 0.0 <= agreement["action_agreement"] <= 1.0
    assert prov["quantization"]["graphs"]["backbone"]["per_channel"] is True
    assert "ReduceMean" in prov["quantization"]["graphs"]["backbone"]["float_ops"]
    assert [s.get("via") for s in prov["steps"]] == ["scenepolicy.export.bundle_builder.build_bundle",
                                                     "scenepolicy.export.bundle_builder.quantize_bundle"]
    assert "precision int8" in (b.root / "NOTICE").read_text().splitlines()[0]


def test_parity_check_catches_graphs_that_differ_from_torch(bundles):
    case, cls, pol, b = bundles("shared_fp32")
    from scenepolicy.export.bundle_builder import _graph_modules

    mods = _graph_modules(cls, pol, case["kind"], case["uses_prev_probs"])
    paths = {r: b.graph_path(r) for r in b.roles}
    frames = load_image_set(synthetic_frames(8, SIZE, seed=5), b.input_spec)
    assert check_parity(mods, paths, frames, case["uses_prev_probs"])["passed"]
    with torch.no_grad():
        pol.head.mlp[2].bias[3] += 0.01  # a torch model that is not what was exported
    try:
        with pytest.raises(ParityError, match=r"q: \d+ value\(s\) off by more than 0.001"):
            check_parity(mods, paths, frames, case["uses_prev_probs"])
    finally:
        with torch.no_grad():
            pol.head.mlp[2].bias[3] -= 0.01


def test_failed_export_keeps_the_old_bundle(tmp_path):
    cls, pol = tiny_models("shared_backbone", DEFAULT_LABELS, SIZE, 0, False)
    out = tmp_path / "bundle"
    (out).mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(UserError, match="not empty and not a bundle"):
        build_bundle(cls, pol, out, version="1.0.0", parity_images=synthetic_frames(4, SIZE))
    assert (out / "notes.txt").read_text() == "mine"
    with pytest.raises(UserError, match="parity frames are required"):
        build_bundle(cls, pol, tmp_path / "b2", version="1.0.0")
    with pytest.raises(UserError, match="--int8 needs calibration frames"):
        build_bundle(cls, pol, tmp_path / "b2", version="1.0.0", int8=True, parity_images=synthetic_frames(4, SIZE))
    with pytest.raises(UserError, match=r"image array has shape \(4, 3, 16, 16\)"):
        build_bundle(cls, pol, tmp_path / "b2", version="1.0.0", parity_images=synthetic_frames(4, 16))
    pol.labels = ("a", "b")
    with pytest.raises(UserError, match="policy was trained with labels"):
        build_bundle(cls, pol, tmp_path / "b2", version="1.0.0", parity_images=synthetic_frames(4, SIZE))
    assert not (tmp_path / "b2").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bundle"]  # no temp folders left behind


def _write_photos(root: Path, n_per_class: int = 2) -> Path:
    from PIL import Image

    rng = np.random.default_rng(3)
    for label in DEFAULT_LABELS:
        d = root / label
        d.mkdir(parents=True)
        for i in range(n_per_class):
            arr = (rng.uniform(0, 255, (4, 4, 3))).astype(np.uint8)
            Image.fromarray(arr).resize((48, 40), Image.BILINEAR).save(d / f"{i}.jpg")
    (root / "high_res_depth").mkdir()
    Image.fromarray(np.zeros((40, 48), np.uint8)).save(root / "high_res_depth" / "x03.png")
    return root


def test_image_folders_give_labelled_frames_and_clear_errors(tmp_path):
    from scenepolicy.preprocess import InputSpec

    photos = _write_photos(tmp_path / "photos")
    s = load_image_set(photos, InputSpec(height=SIZE, width=SIZE), labels=DEFAULT_LABELS)
    assert s.arrays.shape == (2 * C, 3, SIZE, SIZE) and s.arrays.dtype == np.float32
    assert s.labels.tolist() == [i for i in range(C) for _ in range(2)]  # depth PNG skipped
    few = load_image_set(photos, InputSpec(height=SIZE, width=SIZE), limit=3)
    assert len(few) == 3 and few.files[0].endswith("bathroom/0.jpg") and few.files[-1].endswith("living_room/1.jpg")
    with pytest.raises(UserError, match="image folder not found"):
        load_image_set(tmp_path / "nope", InputSpec())
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="no images"):
        load_image_set(tmp_path / "empty", InputSpec())
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "x.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(UserError, match=r"x\.jpg: cannot read this image"):
        load_image_set(tmp_path / "bad", InputSpec())


def test_home_folders_give_every_view_with_its_scene_label(tmp_path):
    from avd_fixture import write_avd_folder

    from scenepolicy.preprocess import InputSpec

    write_avd_folder(tmp_path / "homes", n_points=4, rooms=("kitchen", "living_room"))
    s = load_image_set(tmp_path / "homes", InputSpec(height=SIZE, width=SIZE), limit=0, labels=DEFAULT_LABELS)
    assert len(s) == 4 * 12 and all("jpg_rgb" in f for f in s.files)
    kitchen, living = DEFAULT_LABELS.index("kitchen"), DEFAULT_LABELS.index("living_room")
    assert set(s.labels.tolist()) == {kitchen, living}


def _cli(*argv) -> int:
    return cli_main(["export", *map(str, argv)])


def _cli_v(*argv) -> int:
    return _cli(*argv, "--version", "1.0.0")


def test_cli_refuses_missing_and_wrong_checkpoints(tmp_path, capsys):
    out = tmp_path / "out"
    with pytest.raises(SystemExit):  # --version is required: every bundle says which one it is
        _cli("--policy", tmp_path / "p.pt", "--classifier", tmp_path / "c.pt", "--out", out)
    assert "--version" in capsys.readouterr().err
    assert _cli("--policy", tmp_path / "p.pt", "--classifier", tmp_path / "c.pt", "--out", out, "--version", "2") == 2
    assert "--version '2': not a Semantic Versioning version" in capsys.readouterr().err
    assert _cli_v("--policy", tmp_path / "p.pt", "--classifier", tmp_path / "c.pt", "--out", out) == 2
    assert "c.pt: classifier checkpoint not found" in capsys.readouterr().err
    torch.save({"kind": "policy", "state_dict": {}}, tmp_path / "p.pt")
    torch.save({"kind": "classifier", "state_dict": {}}, tmp_path / "c.pt")
    assert _cli_v("--policy", tmp_path / "c.pt", "--classifier", tmp_path / "p.pt", "--out", out) == 2
    err = capsys.readouterr().err
    assert "p.pt: is a 'policy' checkpoint, not a classifier one (did you swap --policy and --classifier?)" in err
    (tmp_path / "junk.pt").write_bytes(b"\x00garbage")
    assert _cli_v("--policy", tmp_path / "junk.pt", "--classifier", tmp_path / "c.pt", "--out", out) == 2
    assert "junk.pt: cannot read policy checkpoint" in capsys.readouterr().err
    assert _cli_v("--policy", tmp_path / "p.pt", "--classifier", tmp_path / "c.pt", "--out", out, "--int8") == 2
    assert "--int8 needs --calib" in capsys.readouterr().err
    assert _cli_v("--policy", tmp_path / "p.pt", "--classifier", tmp_path / "c.pt", "--out", out) == 2
    assert "--parity DIR is required" in capsys.readouterr().err
    assert not out.exists()


def test_cli_exports_real_training_checkpoints(tmp_path, capsys):
    """``scenepolicy export --int8`` on checkpoints written by the training code (ResNet-18 at 32 px)."""
    classifier_mod = requires.module("scenepolicy.training.classifier", requires.TRAIN_EXTRA)
    policy_mod = requires.module("scenepolicy.training.paper.policy_model", requires.TRAIN_EXTRA)
    torch.manual_seed(0)
    cls = classifier_mod.build_classifier("resnet18", DEFAULT_LABELS, pretrained=False, size=SIZE)
    cls.eval()
    cpath = classifier_mod.save_classifier(tmp_path / "cls.pt", cls, {"data": "synthetic", "seed": 0})
    head_cfg = policy_mod.HeadConfig(feature_dim=cls.feature_dim, n_labels=C, parts=("prev", "cur", "prev_probs"),
                                     hidden=8, n_outputs=5)
    pol = policy_mod.SiamesePolicy(head_cfg)
    ppath = policy_mod.save_policy(tmp_path / "pol.pt", pol, variant="test", config={"seed": 1, "homes": "x"},
                                   labels=DEFAULT_LABELS, labelling=LabellingRule("bayes", 0.8), classifier=str(cpath))
    photos = _write_photos(tmp_path / "photos")
    out = tmp_path / "models" / "t"
    assert _cli("--policy", ppath, "--classifier", cpath, "--out", out, "--parity", photos, "--version", "2.0.0",
                "--int8", "--calib", photos) == 0
    printed = capsys.readouterr().out
    assert "written to" in printed and "parity probs" in printed and "int8 vs fp32" in printed
    b = load_bundle(out)
    m, prov = b.manifest, b.read_provenance()
    assert (b.name, b.version) == ("t", "2.0.0") and b.labelling.kind == "bayes" and b.labelling.stay_prob == 0.8
    assert set(b.roles) == {"backbone", "classifier_head", "policy_head"}  # no own backbone
    assert m.input.mean == (123.675, 116.28, 103.53) and b.graph("backbone").outputs["features"].shape == ["N", 512]
    assert prov["training"]["policy"]["config"] == {"seed": 1, "homes": "x"}
    assert prov["training"]["classifier"]["config"]["data"] == "synthetic"
    assert not os.path.isabs(prov["training"]["policy"]["classifier"])  # the checkpoint named it absolutely
    assert prov["sources"] == {"policy_checkpoint": os.path.relpath(ppath), "classifier_checkpoint": os.path.relpath(cpath)}
    command = prov["steps"][-1]["command"]
    assert command.startswith("scenepolicy export --policy ") and "--version 2.0.0" in command and "--int8" in command
    assert prov["networks"]["classifier"]["architecture"].startswith("ResNet-18 at 32x32 px")
    assert prov["parity"]["n_images"] == 2 * C and prov["parity"]["n_labelled"] == 2 * C
    assert m.precision == "int8" and b.graph("backbone").precision == "int8"
    assert b.graph("policy_head").precision == "fp32"
    assert (out / "NOTICE").read_text().startswith("t 2.0.0: a scenepolicy model bundle")
    agreement = prov["quantization"]["agreement"]
    assert agreement["features_cosine_mean"] > 0.99
    assert {"accuracy_fp32", "accuracy_int8", "accuracy_change", "label_agreement", "action_agreement"} <= set(agreement)
    # the VSM head's constant Q for inherit (-1e4) survives the export
    q = ort_session(b.graph_path("policy_head")).run(
        ["q"], {"f_prev": np.ones((1, 512), np.float32), "f_cur": np.zeros((1, 512), np.float32),
                "prev_probs": np.full((1, C), 0.2, np.float32)})[0]
    assert q.shape == (1, N_ACTIONS) and q[0, 5] == pytest.approx(-1e4)


def test_every_export_command_takes_a_semantic_version(tmp_path, capsys):
    gated = ["export", "gated", "--classifier-bundle", str(tmp_path), "--gate", str(tmp_path), "--policy", "p.pt",
             "--out", str(tmp_path / "o")]
    migrate = ["export", "migrate-manifest", str(tmp_path)]
    fp16 = ["export", "fp16", str(tmp_path), str(tmp_path / "o"), "--frames", str(tmp_path)]
    for argv in (gated, fp16):
        with pytest.raises(SystemExit):
            cli_main(argv)
        assert "--version" in capsys.readouterr().err
        assert cli_main(argv + ["--version", "2.0"]) == 2
        assert "--version '2.0': not a Semantic Versioning version" in capsys.readouterr().err
    assert cli_main(migrate + ["--version", "v2"]) == 2  # keeps the bundle's version unless given a new one
    assert capsys.readouterr().err.strip().endswith("manifest.json: not found: not a bundle folder")
