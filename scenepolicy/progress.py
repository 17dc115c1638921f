"""Progress output that suits where it goes.

On a terminal, ``progress_bar`` is a tqdm bar (redrawn in place). Anywhere else (a log file, a
pipe, CI) it writes plain lines instead of carriage-return redraws: one when a stage starts,
one each time another ``step_pct`` percent is done (10 by default) and one when it ends, each
with the count, the percentage, the elapsed time and the last ``set_postfix`` values::

    features: 0/1440 views (0%)
    features: 144/1440 views (10%) 4 s
    ...
    features: 1440/1440 views (100%) in 41 s

``SCENEPOLICY_PROGRESS=lines`` forces the plain lines on a terminal too, ``bar`` forces tqdm,
``off`` silences both.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any, Iterable, TextIO


def _mode(file: TextIO) -> str:
    env = os.environ.get("SCENEPOLICY_PROGRESS", "").strip().lower()
    if env in ("lines", "bar", "off"):
        return env
    try:
        return "bar" if file.isatty() else "lines"
    except (AttributeError, ValueError):  # a closed or file-like object without isatty
        return "lines"


class LineProgress:
    """tqdm's small interface (``update``, ``set_postfix``, ``set_description``, ``write``,
    ``close``, context manager, iteration), written as whole lines."""

    def __init__(self, iterable: Iterable | None = None, total: int | None = None, desc: str = "", unit: str = "it",
                 file: TextIO | None = None, step_pct: float = 10.0, disable: bool = False, **_: Any):
        self.iterable = iterable
        if total is None and iterable is not None and hasattr(iterable, "__len__"):
            total = len(iterable)  # type: ignore[arg-type]
        self.total, self.desc, self.unit = total, desc, unit
        self.file = file or sys.stderr
        self.step = max(1e-9, float(step_pct))
        self.disable = disable
        self.n = 0
        self.t0 = time.perf_counter()
        self.postfix = ""
        self._next_pct = self.step
        self._closed = False
        self._line(start=True)

    # --- output
    def _line(self, start: bool = False, end: bool = False) -> None:
        if self.disable:
            return
        head = f"{self.desc}: " if self.desc else ""
        if self.total:
            count = f"{self.n}/{self.total} {self.unit} ({100.0 * self.n / self.total:.0f}%)"
        else:
            count = f"{self.n} {self.unit}"
        dt = time.perf_counter() - self.t0
        when = "" if start else (f" in {dt:.0f} s" if end else f" {dt:.0f} s")
        post = f" {self.postfix}" if self.postfix and not start else ""
        print(f"{head}{count}{when}{post}", file=self.file, flush=True)

    def update(self, n: int = 1) -> None:
        self.n += n
        if not self.total:
            return
        pct = 100.0 * self.n / self.total
        if pct >= self._next_pct and self.n < self.total:
            self._line()
            while self._next_pct <= pct:
                self._next_pct += self.step

    def set_postfix(self, ordered_dict: dict | None = None, refresh: bool = True, **kw: Any) -> None:
        items = {**(ordered_dict or {}), **kw}
        self.postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def set_description(self, desc: str, refresh: bool = True) -> None:
        self.desc = desc

    def write(self, s: str, file: TextIO | None = None, end: str = "\n") -> None:
        """A message line (tqdm.write's signature); printed even when the progress lines are off."""
        print(s, file=file or self.file, end=end, flush=True)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._line(end=True)

    # --- protocols
    def __enter__(self) -> "LineProgress":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __iter__(self):
        for x in self.iterable or ():
            yield x
            self.update(1)
        self.close()


def progress_bar(iterable: Iterable | None = None, *, total: int | None = None, desc: str = "", unit: str = "it",
                 enabled: bool = True, file: TextIO | None = None, mininterval: float = 2.0, step_pct: float = 10.0,
                 **kw: Any):
    """A tqdm bar on a terminal (where tqdm is installed), ``LineProgress`` elsewhere; nothing at
    all when not ``enabled``. Writes to ``file`` (default stderr)."""
    file = file or sys.stderr
    mode = _mode(file)
    if not enabled or mode == "off":
        return LineProgress(iterable, total=total, desc=desc, unit=unit, file=file, disable=True)
    if mode == "bar":
        try:
            from tqdm import tqdm
        except ImportError:  # tqdm comes with the train extra; the core does without it
            pass
        else:
            return tqdm(iterable, total=total, desc=desc, unit=unit, file=file, mininterval=mininterval, **kw)
    return LineProgress(iterable, total=total, desc=desc, unit=unit, file=file, step_pct=step_pct)
