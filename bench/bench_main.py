"""How every benchmark script ends: a ``UserError`` (a missing bundle, folder or photos) is printed
as ``bench/<script>.py: message`` and exits 2, never as a traceback."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Callable, NoReturn

from scenepolicy.errors import UserError


def run_main(main: Callable[[], int], script_file: str) -> NoReturn:
    """``raise SystemExit(main())``, with a user's error as one line on stderr (exit 2)."""
    try:
        code = main()
    except UserError as e:
        print(f"bench/{Path(script_file).name}: {e}", file=sys.stderr)
        code = 2
    raise SystemExit(code)
