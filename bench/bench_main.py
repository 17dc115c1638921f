"""How every benchmark script ends: a ``UserError`` (a missing bundle, folder or photos) is printed
as ``bench/<script>.py: message`` and exits 2, never as a traceback; with ``--json`` stdout carries
the JSON alone (``json_only``)."""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path
from typing import Callable, Iterator, NoReturn

from scenepolicy.errors import UserError


def run_main(main: Callable[[], int], script_file: str) -> NoReturn:
    """``raise SystemExit(main())``, with a user's error as one line on stderr (exit 2)."""
    try:
        code = main()
    except UserError as e:
        print(f"bench/{Path(script_file).name}: {e}", file=sys.stderr)
        code = 2
    raise SystemExit(code)


@contextlib.contextmanager
def json_only(enabled: bool) -> Iterator[None]:
    """With ``enabled``, whatever the work inside writes to stdout (a library's print, a native
    library writing to file descriptor 1) goes to stderr, so that stdout carries the JSON alone."""
    if not enabled:
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        with contextlib.redirect_stdout(sys.stderr):
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
