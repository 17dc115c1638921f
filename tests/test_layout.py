"""The arrows of docs/ARCHITECTURE.md: each part imports only the parts before it, and the serving
side (core, data readers, service, replay CLI) never imports torch.

Statically, every import statement of every module (those inside functions too) is read with
`ast`; dynamically, every module of a torch-free part is imported in a fresh interpreter with
torch blocked."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"scenepolicy": ROOT / "scenepolicy", "sim": ROOT / "sim", "training": ROOT / "training",
           "export": ROOT / "export", "service": ROOT / "service", "clients": ROOT / "clients"}
PARTS = ("sim", "training", "export", "service", "clients")
# part -> parts of the namespace it must not import (the core `scenepolicy` and `data` are open to all)
FORBIDDEN = {
    "scenepolicy": set(PARTS),
    "sim": {"training", "export", "service", "clients"},
    "training": {"export", "service", "clients"},
    "export": {"service", "clients"},
    "service": {"sim", "training", "export", "clients", "data"},
    "clients": {"sim", "training", "export", "service"},
}
TORCH_FREE = ("scenepolicy", "service", "clients")


def modules(part: str) -> list[tuple[str, Path]]:
    folder = FOLDERS[part]
    out = []
    for path in sorted(folder.rglob("*.py")):
        rel = path.relative_to(folder)
        if rel.parts[0] in ("python", "ros2"):  # clients/python and clients/ros2 are their own distributions
            continue
        names = [p for p in rel.with_suffix("").parts if p != "__init__"]
        prefix = "scenepolicy" if part == "scenepolicy" else f"scenepolicy.{part}"
        out.append((".".join([prefix, *names]), path))
    return out


def imported_names(path: Path, module: str) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            assert not node.level, f"{path}: relative import (the project imports by full name)"
            if node.module:
                names.add(node.module)
                names.update(f"{node.module}.{a.name}" for a in node.names)
    return names


def target_part(name: str) -> str | None:
    bits = name.split(".")
    if bits[0] != "scenepolicy" or len(bits) < 2:
        return None
    return bits[1] if bits[1] in (*PARTS, "data") else None


@pytest.mark.parametrize("part", list(FORBIDDEN))
def test_imports_point_forward(part):
    wrong = []
    for module, path in modules(part):
        own = "data" if module.startswith("scenepolicy.data") else part
        forbidden = FORBIDDEN[part] - {own}
        if own == "data":
            forbidden = set(PARTS)
        for name in imported_names(path, module):
            if target_part(name) in forbidden:
                wrong.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not wrong, "\n".join(wrong)


def test_no_top_level_part_names_are_imported():
    """Code imports `scenepolicy.training`, never a bare `training` that only resolves from the repo root."""
    wrong = []
    for part in FOLDERS:
        for module, path in modules(part):
            for name in imported_names(path, module):
                if name.split(".")[0] in PARTS:
                    wrong.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not wrong, "\n".join(wrong)


BLOCK_TORCH = """
import importlib, sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name == "torch" or name.startswith("torch."):
            raise ImportError("torch is blocked: " + name)
sys.meta_path.insert(0, Block())
for name in sys.argv[1:]:
    importlib.import_module(name)
assert "torch" not in sys.modules
print(len(sys.argv) - 1)
"""


@pytest.mark.parametrize("part", TORCH_FREE)
def test_serving_side_imports_without_torch(part, tmp_path):
    names = [m for m, _ in modules(part)]
    if part == "scenepolicy":
        names += [m for m, _ in modules("scenepolicy") if m.startswith("scenepolicy.data")]
    out = subprocess.run([sys.executable, "-c", BLOCK_TORCH, *names], cwd=tmp_path, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert int(out.stdout.split()[-1]) == len(names)
