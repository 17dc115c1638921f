"""``scenepolicy eval`` end to end on tiny AVD-layout homes: a tiny ONNX bundle, torch
checkpoints (several policy seeds, a VSM head), and the errors a user can make."""

import json
from pathlib import Path

import numpy as np
import pytest

from scenepolicy.cli import main
from scenepolicy.labelling import LabellingRule

LABELS = ("bathroom", "bedroom", "dining_room", "kitchen", "living_room")


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from avd_fixture import write_avd_folder

    root = tmp_path_factory.mktemp("eval")
    for split, names in (("test", ("Home_011_1", "Home_012_1")), ("val", ("Home_013_1",))):
        for i, n in enumerate(names):
            write_avd_folder(root / split, n_points=16, name=n, scene=int(n[5:8]), cols=4, image_size=16,
                             rooms=("bathroom", "kitchen"), seed=i)
    return root


@pytest.fixture(scope="module")
def bundle(world):
    from scenepolicy.export.tiny_bundle import make_tiny_bundle

    return make_tiny_bundle(world / "bundle", size=32, labelling={"kind": "bayes", "stay_prob": 0.9})


def _eval(capsys, *argv):
    rc = main(["eval", *map(str, argv), "--json", "--quiet", "--bulk-threads", "1"])
    out = capsys.readouterr()
    return rc, out


def _ort_reference(home_dir, bundle_dir, paths, rule):
    """Ours recomputed independently: ORT sessions on the bundle graphs + training.paper.walk."""
    import onnxruntime as ort

    from scenepolicy.bundle import load_bundle
    from scenepolicy.preprocess import load_array
    from scenepolicy.data.avd import load_home
    from scenepolicy.training.paper.walk import walk_path

    b = load_bundle(bundle_dir)
    s = {r: ort.InferenceSession(str(b.graph_path(r)), providers=["CPUExecutionProvider"]) for r in ("backbone", "classifier_head", "policy_head")}
    home = load_home(home_dir)
    x = np.stack([load_array(home.image_path(v), b.input_spec) for v in home.all_views()])
    f = s["backbone"].run(None, {"image": x})[0]
    p = s["classifier_head"].run(None, {"features": f})[0]

    class A:
        features, probs = f, p

    def q(fp, fc, pp):
        return s["policy_head"].run(None, {"f_prev": fp[None], "f_cur": fc[None], "prev_probs": pp[None].astype(np.float32)})[0][0]

    recs = [walk_path(home, path, A, q, rule, labels=b.labels) for path in paths]
    return home, np.mean([r.correct for path in recs for r in path]), p


def test_eval_bundle_end_to_end(world, bundle, capsys, tmp_path):
    out = tmp_path / "out"
    rc, cap = _eval(capsys, "--data", world / "test", "--bundle", bundle, "--out", out, "--paths", 15, "--seed", 3,
                    "--methods", "srm,srm-bayes,srm-bayes-k2,srm-bayes-k3,threshold,none,random,ours,oracle,oracle-any",
                    "--timed-nodes", 12)
    assert rc == 0, cap.err
    rep = json.loads(cap.out)
    assert rep == json.loads((out / "results.json").read_text())
    for f in ("results.md", "fig6_paths.png", "fig7_path.png"):
        assert (out / f).stat().st_size > 1000
    m = rep["methods"]
    assert set(m) == {"srm", "srm-bayes", "srm-bayes-k2", "srm-bayes-k3", "threshold", "none", "random", "ours",
                      "oracle-confident", "oracle-best", "oracle-any"}
    homes = [h["name"] for h in rep["homes"]]
    assert homes == ["Home_011_1", "Home_012_1"] and all(h["paths"] == 15 for h in rep["homes"])
    # tuning came from the sibling val folder, never from the test homes
    assert rep["tuning"]["homes"] == ["Home_013_1"]
    assert m["srm-bayes"]["params"]["stay_prob"] == rep["tuning"]["stay_prob"]
    assert m["srm"]["avg"]["runs_per_node"] == 1.0 and m["srm"]["avg"]["inherit_rate"] == 0.0
    assert m["none"]["per_home"] == m["srm"]["per_home"]
    assert 1 / 3 <= m["srm-bayes-k3"]["avg"]["runs_per_node"] <= 0.5
    assert 0.5 <= m["srm-bayes-k2"]["avg"]["runs_per_node"] <= 0.75
    assert m["oracle-confident"]["avg"]["runs_per_node"] == 12.0
    for h in homes:
        assert m["oracle-best"]["per_home"][h]["acc"] >= m["srm"]["per_home"][h]["acc"]
        assert m["oracle-any"]["per_home"][h]["acc"] >= m["oracle-best"]["per_home"][h]["acc"]
    for r in m.values():
        assert r["mct"]["backend"] == "onnxruntime fp32" and r["mct"]["threads"] == 1 and r["mct"]["nodes_timed"] == 12
        assert r["mct"]["ms_per_node"] > 0
    # the replay runs exactly the method's graphs: no policy for the baselines, the policy head for ours
    assert m["srm"]["mct"]["parts_ms"]["policy"] == 0.0 and m["oracle-best"]["mct"]["parts_ms"]["policy"] == 0.0
    assert m["ours"]["mct"]["parts_ms"]["policy"] > 0 and m["ours"]["mct"]["parts_ms"]["backbone"] > 0
    # Ours is the bundle's policy with the bundle's labelling rule, walked as training.paper.walk does
    from scenepolicy.data.paths import generate_paths, home_seed
    from scenepolicy.data.avd import load_home

    h0 = load_home(world / "test" / homes[0])
    paths = generate_paths(h0, 15, home_seed(3, h0.name), 4, 12)
    _, acc, probs = _ort_reference(world / "test" / homes[0], bundle, paths, LabellingRule("bayes", 0.9))
    assert m["ours"]["per_home"][homes[0]]["acc"] == pytest.approx(acc)
    assert m["ours"]["params"]["labelling"] == {"kind": "bayes", "stay_prob": 0.9}
    # SRM from the same per-view probabilities
    from scenepolicy.training.baselines import srm, truth_indices
    from scenepolicy.data.metrics import home_metrics

    assert m["srm"]["per_home"][homes[0]]["acc"] == pytest.approx(home_metrics(srm(paths, probs, truth_indices(h0, LABELS)))["acc"])
    md = (out / "results.md").read_text()
    assert "## Table II" in md and "## Table III" in md and "INFLATED" in md and "onnxruntime fp32" in md


def _checkpoints(tmp: Path):
    from scenepolicy.training.backbones import build_backbone
    from scenepolicy.training.classifier import SceneClassifier, save_classifier
    from scenepolicy.training.paper.policy_model import HeadConfig, SiamesePolicy, save_policy
    from scenepolicy.preprocess import InputSpec
    import torch

    torch.manual_seed(0)
    clf = SceneClassifier(build_backbone("efficientnet_lite0", False), LABELS, InputSpec(32, 32))
    cpath = save_classifier(tmp / "clf.pt", clf)
    pols = []
    for seed in (1, 2):
        torch.manual_seed(seed)
        pol = SiamesePolicy(HeadConfig(feature_dim=clf.feature_dim, n_labels=5, parts=("prev", "cur", "prev_probs")))
        pols.append(save_policy(tmp / f"pol{seed}.pt", pol, variant="siamese", config={}, labels=LABELS,
                                labelling=LabellingRule("overwrite"), classifier=str(cpath)))
    torch.manual_seed(5)
    vsm = SiamesePolicy(HeadConfig(feature_dim=clf.feature_dim, n_labels=5, n_outputs=5))
    vpath = save_policy(tmp / "vsm.pt", vsm, variant="vsm", config={}, labels=LABELS, labelling=LabellingRule("bayes", 0.9),
                        classifier=str(cpath))
    return cpath, pols, vpath


def test_eval_checkpoints_seeds_and_vsm(world, capsys, tmp_path):
    cpath, pols, vpath = _checkpoints(tmp_path)
    out = tmp_path / "out"
    rc, cap = _eval(capsys, "--data", world / "test" / "Home_012_1", "--seeds-policies", ",".join(map(str, pols)), "--vsm", vpath,
                    "--methods", "srm,vsm,ours", "--out", out, "--paths", 10, "--timed-nodes", 8,
                    "--tune-on", world / "val")
    assert rc == 0, cap.err
    rep = json.loads(cap.out)
    ours, vsm = rep["methods"]["ours"], rep["methods"]["vsm"]
    assert ours["n_seeds"] == 2 and len(ours["seeds"]) == 2
    accs = [s["avg"]["acc"] for s in ours["seeds"]]
    assert ours["avg"]["acc"] == pytest.approx(np.mean(accs))
    assert ours["std"]["acc"] == pytest.approx(np.std(accs, ddof=1))
    assert ours["mct"]["backend"].startswith("torch")
    # VSM: classifier on the initial view and the chosen one, never inherits: re > 1
    assert vsm["avg"]["inherit_rate"] == 0.0 and vsm["avg"]["runs_per_node"] >= 1.0 and (vsm["avg"]["re"] or 1e9) > 1.0
    assert vsm["params"]["labelling"] == {"kind": "bayes", "stay_prob": rep["tuning"]["stay_prob"]}
    assert "(2 seeds)" in (out / "results.md").read_text()


def test_eval_faithful_reference_row(world, capsys, tmp_path):
    cpath, pols, _ = _checkpoints(tmp_path)
    out = tmp_path / "out"
    rc, cap = _eval(capsys, "--data", world / "test" / "Home_012_1", "--seeds-policies", str(pols[0]),
                    "--faithful", ",".join(map(str, pols)), "--out", out, "--paths", 8, "--timed-nodes", 4,
                    "--methods", "faithful,ours")
    assert rc == 0, cap.err
    rep = json.loads(cap.out)
    faithful, ours = rep["methods"]["faithful"], rep["methods"]["ours"]
    assert faithful["n_seeds"] == 2 and ours["n_seeds"] == 1
    # the same first checkpoint walks the same paths: identical figures for that seed
    assert faithful["seeds"][0]["avg"] == ours["seeds"][0]["avg"]
    assert "Paper-faithful policy (reference)" in (out / "results.md").read_text()
    rc, cap = _eval(capsys, "--data", world / "test" / "Home_012_1", "--seeds-policies", str(pols[0]),
                    "--methods", "faithful", "--out", tmp_path / "o2")
    assert rc == 2 and "--faithful" in cap.err


def test_eval_vsm_checkpoint_next_to_bundle_is_timed_on_ort(world, bundle, capsys, tmp_path):
    import torch

    from scenepolicy.training.paper.policy_model import HeadConfig, SiamesePolicy, save_policy

    torch.manual_seed(4)
    vsm = SiamesePolicy(HeadConfig(feature_dim=16, n_labels=5, n_outputs=5))
    vpath = save_policy(tmp_path / "vsm16.pt", vsm, variant="vsm", config={}, labels=LABELS,
                        labelling=LabellingRule("bayes", 0.9), classifier=None)
    rc, cap = _eval(capsys, "--data", world / "test" / "Home_011_1", "--bundle", bundle, "--vsm", vpath,
                    "--methods", "vsm", "--out", tmp_path / "o", "--paths", 6, "--timed-nodes", 5)
    assert rc == 0, cap.err
    v = json.loads(cap.out)["methods"]["vsm"]
    assert v["mct"]["backend"] == "onnxruntime fp32" and v["mct"]["parts_ms"]["policy"] > 0
    assert (tmp_path / "o" / "cache" / "vsm-vsm16-head.onnx").is_file()


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--data", "{w}/nope", "--bundle", "{b}"], "nope: --data folder not found"),
        (["--data", "{w}/test", "--bundle", "{b}", "--methods", "srm,magic"], "unknown method 'magic'"),
        (["--data", "{w}/test"], "give the models: --bundle DIR, or --policy CKPT"),
        (["--data", "{w}/test", "--bundle", "{w}/no_bundle"], "no_bundle: bundle folder not found"),
        (["--data", "{w}/test", "--policy", "{w}/missing.pt", "--classifier", "{w}/missing_clf.pt"], "missing_clf.pt: classifier checkpoint not found"),
        (["--data", "{w}/test", "--policy", "{w}/p.onnx", "--classifier", "{w}/c.onnx"], "pass the bundle folder"),
        (["--data", "{w}/test", "--bundle", "{b}", "--classifier", "{w}/c.pt"], "not both"),
        (["--data", "{w}/test", "--bundle", "{b}", "--paths", "0"], "--paths must be >= 1"),
        (["--data", "{w}/test", "--bundle", "{b}", "--methods", "srm-bayes", "--tune-on", "{w}/test"], "tuning homes are the test homes"),
    ],
)
def test_eval_bad_inputs_are_user_errors(world, bundle, capsys, tmp_path, monkeypatch, argv, needle):
    argv = [a.format(w=world, b=bundle) for a in argv]
    monkeypatch.chdir(tmp_path)  # no models/default here: no model given means no model
    if "--paths" not in argv:
        argv += ["--paths", "3"]
    rc, cap = _eval(capsys, *argv, "--out", tmp_path / "o")
    assert rc == 2
    assert cap.err.startswith("scenepolicy eval: ") and needle in cap.err, cap.err


def test_eval_two_input_bundle(world, capsys, tmp_path):
    """The paper's two-input policy: the walk feeds it images (previous node's and this one's)."""
    from scenepolicy.export.tiny_bundle import make_tiny_bundle

    b = make_tiny_bundle(tmp_path / "b2", kind="two_input", size=32, uses_prev_probs=False, labelling={"kind": "overwrite"})
    rc, cap = _eval(capsys, "--data", world / "test" / "Home_011_1", "--bundle", b, "--methods", "srm,ours",
                    "--out", tmp_path / "o", "--paths", 5, "--timed-nodes", 5)
    assert rc == 0, cap.err
    ours = json.loads(cap.out)["methods"]["ours"]
    assert ours["mct"]["parts_ms"]["policy"] > 0 and ours["params"]["labelling"]["kind"] == "overwrite"
    assert ours["per_home"]["Home_011_1"]["nodes"] >= 5 * 4


def test_eval_policy_trained_on_another_classifier_is_a_user_error(world, bundle, capsys, tmp_path):
    import torch

    from scenepolicy.training.paper.policy_model import HeadConfig, SiamesePolicy, save_policy

    torch.manual_seed(0)
    p = save_policy(tmp_path / "p1280.pt", SiamesePolicy(HeadConfig(feature_dim=1280, n_labels=5)), variant="siamese",
                    config={}, labels=LABELS, labelling=LabellingRule("overwrite"), classifier=None)
    rc, cap = _eval(capsys, "--data", world / "test" / "Home_011_1", "--bundle", bundle, "--policy", p,
                    "--methods", "ours", "--out", tmp_path / "o", "--paths", 3)
    assert rc == 2 and "1280-d features but the classifier gives 16-d" in cap.err, cap.err


def test_eval_vsm_without_checkpoint_is_a_one_line_note(world, bundle, capsys, tmp_path):
    """`eval --methods vsm` without --vsm: a note, exit 0; with other methods they still run."""
    rc = main(["eval", "--data", str(world / "test"), "--bundle", str(bundle), "--methods", "vsm", "--out", str(tmp_path / "o"),
               "--paths", "3", "--quiet"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    lines = cap.out.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("note: vsm skipped: no VSM checkpoint given") and "--vsm CKPT" in lines[0]
    assert cap.err == ""
    rc, cap = _eval(capsys, "--data", world / "test" / "Home_011_1", "--bundle", bundle, "--methods", "srm,vsm",
                    "--out", tmp_path / "o2", "--paths", 3, "--timed-nodes", 3)
    assert rc == 0, cap.err
    rep = json.loads(cap.out)  # with --json the note goes to stderr: stdout stays one JSON document
    assert set(rep["methods"]) == {"srm"} and "vsm" in rep["skipped"] and "note: vsm skipped" in cap.err
    assert "vsm skipped" in (tmp_path / "o2" / "results.md").read_text()


def test_eval_warnings_on_stdout_and_progress_lines_on_stderr(world, bundle, capsys, tmp_path, monkeypatch):
    """Untuned baselines warn on stdout; progress on stderr is whole lines (no carriage returns)
    when stderr is not a terminal, as under pytest."""
    monkeypatch.delenv("SCENEPOLICY_PROGRESS", raising=False)
    home = world / "test" / "Home_012_1"  # its parent has no val/ sibling: nothing to tune on
    rc = main(["eval", "--data", str(home), "--bundle", str(bundle), "--methods", "srm,srm-bayes,threshold", "--out",
               str(tmp_path / "o"), "--paths", "4", "--timed-nodes", "3", "--bulk-threads", "1"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    warn = [ln for ln in cap.out.splitlines() if ln.startswith("warning: ")]
    assert len(warn) == 1 and "srm-bayes, threshold untuned" in warn[0] and "--tune-on DIR" in warn[0]
    assert "\r" not in cap.err
    assert "features of 1 home(s): 0/192 views (0%)" in cap.err and "features of 1 home(s): 192/192 views (100%) in" in cap.err
    assert "[3/3] threshold" in cap.err and "walks: 3/3 methods (100%)" in cap.err
    assert "untuned" in (tmp_path / "o" / "results.md").read_text()


def test_panel_warning_for_homes_unlike_the_bundles(world, tmp_path):
    """Simulated homes without photo panels, a bundle trained on homes with them: a warning."""
    import shutil
    from types import SimpleNamespace

    from scenepolicy.data.avd import load_homes
    from scenepolicy.training.evaluate import panel_warnings

    shutil.copytree(world / "test" / "Home_011_1", tmp_path / "h" / "Home_011_1")
    (tmp_path / "h" / "Home_011_1" / "home.json").write_text(json.dumps({"photo_panels": []}))
    homes = load_homes(tmp_path / "h")
    provenance = {"training": {"classifier": {"data": "places5/train", "sim_homes": "with --photos"}}}
    trained = SimpleNamespace(read_provenance=lambda: provenance, policy_kind="shared_backbone")
    (w,) = panel_warnings(homes, trained)
    assert "Home_011_1 have no photo panels" in w and "--photos" in w and "`" not in w
    assert panel_warnings(homes, SimpleNamespace(read_provenance=dict, policy_kind="shared_backbone")) == []
    (tmp_path / "h" / "Home_011_1" / "home.json").write_text(json.dumps({"photo_panels": [[0, "a.jpg"]]}))
    assert panel_warnings(load_homes(tmp_path / "h"), trained) == []


def test_eval_help_opens_short_and_plain(capsys):
    import pytest as _pytest

    with _pytest.raises(SystemExit) as e:
        main(["eval", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    head = out.split("\n\n")[1]  # the paragraph after the usage lines
    assert head.startswith("Evaluate labelling methods on test homes") and len(head.splitlines()) <= 4
    assert out.index("options:") < out.index("Accuracy figures come from")  # the long prose comes after the options
    assert "`" not in out
