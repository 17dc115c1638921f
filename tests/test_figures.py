"""The evaluation's pictures carry a title, axis labels where they have axes, and a legend for
their colours; fig7 reads look-around results (no single action, several classified views)."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from synthetic_homes import LABELS, synthetic_home

from scenepolicy.data.metrics import NodeResult


@pytest.fixture
def home(tmp_path):
    h = synthetic_home("Home_950_1", rows=2, cols=3, rooms=(0, 0, 3), root=tmp_path / "Home_950_1")
    (h.root / "jpg_rgb").mkdir(parents=True)
    for p in h.points:
        for name in p.views:
            Image.fromarray(np.full((24, 24, 3), 40 * p.index % 255, np.uint8)).save(h.root / "jpg_rgb" / name)
    return h


@pytest.fixture
def saved(monkeypatch):
    """The matplotlib figures the figure functions save (kept open for inspection)."""
    from scenepolicy.training import figures as F

    figs = []

    def keep(fig, png):
        figs.append(fig)
        return png

    monkeypatch.setattr(F, "_save", keep)
    return figs


def _results(home) -> list[NodeResult]:
    truth = [LABELS.index(p.label) for p in home.points]
    return [
        NodeResult(point=0, initial=(0, 0), action=None, classified=((0, 0), (0, 2)), label=truth[0], score=0.8, correct=True, inherited=False),
        NodeResult(point=1, initial=(1, 0), action=None, classified=(), label=truth[0], score=0.7, correct=truth[1] == truth[0], inherited=True),
        NodeResult(point=2, initial=(2, 3), action=None, classified=((2, 1),), label=(truth[2] + 1) % 5, score=0.4, correct=False, inherited=False),
        NodeResult(point=5, initial=(5, 0), action=2, classified=((5, 0),), label=truth[5], score=0.9, correct=True, inherited=False),
    ]


def test_fig7_path_strip_titles_legend_and_look_around_views(home, saved, tmp_path):
    from scenepolicy.training.figures import path_strip

    path_strip(home, _results(home), LABELS, tmp_path / "f7.png", title="one path")
    (fig,) = saved
    assert fig._suptitle.get_text() == "one path"
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == ["right, by the classifier", "right, label inherited", "wrong"]
    titles = [ax.get_title() for ax in fig.axes[len(_results(home)):2 * len(_results(home))]]
    assert titles == ["views 0, +60 deg", "inherit", "view -60 deg", "rotate_0"]


def test_fig6_path_instances_axes_and_legend(home, saved, tmp_path):
    from scenepolicy.training.figures import path_instances

    path_instances(home, [_results(home)], LABELS, tmp_path / "f6.png")
    (fig,) = saved
    assert fig._suptitle.get_text()
    ax = fig.axes[0]
    assert ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "z (m)" and ax.get_title()
    texts = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "error" in texts and any(t.startswith("room: ") for t in texts)


def test_frontier_ticks_never_crowd_and_figure_has_one_legend(tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from scenepolicy.training import frontier_plot as FP

    for lo, hi in ((0.15, 2.5), (0.3, 1.1), (0.05, 12.0), (0.9, 1.1)):
        ticks = FP._log_ticks(lo, hi)
        gaps = np.diff(np.log(ticks)) / (np.log(hi) - np.log(lo))
        assert (gaps >= 0.09).all(), (lo, hi, ticks)
    run = {"methods": {
        "ours": {"avg": {"acc": 0.6, "runs_per_node": 0.3, "re": 0.5}, "std": {"acc": 0.01},
                 "frontier": [{"run_price": c, "acc": 0.5 + r / 4, "runs_per_node": r, "re": 1.0, "acc_std": 0.01}
                              for c, r in ((0.5, 0.2), (0.25, 0.5), (0.1, 0.9))]},
        "srm": {"name": "SRM (initial view)", "avg": {"acc": 0.45, "runs_per_node": 1.0, "re": 2.0}},
        "srm-bayes": {"name": "SRM-Bayes", "avg": {"acc": 0.58, "runs_per_node": 1.0, "re": 1.7}},
    }}
    shown = []
    monkeypatch.setattr(plt, "close", lambda fig: shown.append(fig))
    FP.frontier_figure([("a", run), ("b", run)], tmp_path / "f.png")
    (fig,) = shown
    assert fig._suptitle.get_text() and len(fig.legends) == 1
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert len(labels) == len(set(labels)) == 4  # each entry once, not once per panel
    for ax in fig.axes:
        assert ax.get_title() and ax.get_xlabel() and ax.get_ylabel()
    assert (tmp_path / "f.png").stat().st_size > 1000


def test_classifier_curves_name_every_line(tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from scenepolicy.training.train_classifier import plot_curves

    shown = []
    monkeypatch.setattr(plt, "close", lambda fig: shown.append(fig))
    hist = [{"epoch": e, "train_loss": 1 / e, "val_loss": 0.5, "train_acc": 0.7, "val_acc": 0.8, "val_acc_sim": 0.5} for e in (1, 2, 3)]
    plot_curves(hist, tmp_path / "c.png", best_epoch=2)
    (fig,) = shown
    assert fig._suptitle.get_text()
    loss, acc = fig.axes
    assert loss.get_title() and acc.get_title() and acc.get_xlabel() == "epoch"
    names = [t.get_text() for t in acc.get_legend().get_texts()]
    assert "validation: simulated homes' views" in names and "validation: held-out photos" in names
    assert len(names) == len(acc.get_lines()) + 1  # every line named, plus the selected-epoch band
