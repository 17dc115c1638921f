"""Progress output: a tqdm bar on a terminal, whole lines (never a carriage return) elsewhere."""

from __future__ import annotations

import io
import sys

from scenepolicy.progress import LineProgress, progress_bar


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_lines_when_not_a_terminal(monkeypatch):
    monkeypatch.delenv("SCENEPOLICY_PROGRESS", raising=False)
    buf = io.StringIO()
    with progress_bar(total=200, desc="features", unit="views", file=buf) as bar:
        assert isinstance(bar, LineProgress)
        for _ in range(20):
            bar.update(10)
        bar.set_postfix(loss="0.31")
    out = buf.getvalue()
    assert "\r" not in out
    lines = out.splitlines()
    assert lines[0] == "features: 0/200 views (0%)"
    assert len(lines) == 11  # the start, one per 10% up to 90%, the end
    assert lines[1].startswith("features: 20/200 views (10%) ")
    assert lines[-1].startswith("features: 200/200 views (100%) in ") and lines[-1].endswith("loss=0.31")


def test_iterable_and_off(monkeypatch):
    monkeypatch.delenv("SCENEPOLICY_PROGRESS", raising=False)
    buf = io.StringIO()
    assert list(progress_bar(range(5), desc="eval", unit="batches", file=buf)) == [0, 1, 2, 3, 4]
    assert buf.getvalue().splitlines()[-1].startswith("eval: 5/5 batches (100%) in ")
    quiet = io.StringIO()
    with progress_bar(total=3, desc="x", file=quiet, enabled=False) as bar:
        bar.update(3)
    assert quiet.getvalue() == ""
    monkeypatch.setenv("SCENEPOLICY_PROGRESS", "off")
    with progress_bar(total=3, desc="x", file=quiet) as bar:
        bar.update(3)
        bar.write("a message still shows")
    assert quiet.getvalue() == "a message still shows\n"


def test_bar_on_a_terminal(monkeypatch):
    monkeypatch.delenv("SCENEPOLICY_PROGRESS", raising=False)
    from tqdm import tqdm

    bar = progress_bar(total=3, desc="x", file=_Tty())
    assert isinstance(bar, tqdm)
    bar.close()
    monkeypatch.setenv("SCENEPOLICY_PROGRESS", "lines")
    assert isinstance(progress_bar(total=3, desc="x", file=_Tty()), LineProgress)


def test_lines_on_a_terminal_without_tqdm(monkeypatch):
    """The core needs only numpy, pillow and pydantic: without tqdm (a serving install) a terminal gets the lines."""
    monkeypatch.delenv("SCENEPOLICY_PROGRESS", raising=False)
    monkeypatch.setitem(sys.modules, "tqdm", None)  # import tqdm raises ImportError
    tty = _Tty()
    with progress_bar(total=2, desc="x", unit="views", file=tty) as bar:
        assert isinstance(bar, LineProgress)
        bar.update(2)
    assert tty.getvalue().splitlines()[0] == "x: 0/2 views (0%)"


def test_no_raw_tqdm_left():
    """Every progress display goes through scenepolicy.progress (tqdm only behind it)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    users = [str(p.relative_to(root)) for d in ("scenepolicy", "sim", "training", "export", "service", "clients", "scripts")
             for p in (root / d).rglob("*.py") if "tqdm" in p.read_text() and p.name != "progress.py"]
    assert not users, users
