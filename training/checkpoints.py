"""Reading torch files with one kind of error: a missing or unreadable file is the user's to
fix, so it becomes a UserError naming the file and what to pass instead."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from scenepolicy.errors import UserError


def read_torch_file(path: str | Path, what: str, how: str, weights_only: bool = False) -> Any:
    """``torch.load`` on CPU; ``what`` names the file kind, ``how`` says where to get a good one."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: {what} not found ({how})")
    try:
        return torch.load(path, map_location="cpu", weights_only=weights_only)
    except Exception as e:  # noqa: BLE001 - any unreadable file is the user's to fix
        raise UserError(f"{path}: cannot read {what} ({type(e).__name__}: {str(e)[:200]}); {how}") from None
