"""Nothing outside tests/ imports from tests/: no module, script or benchmark puts tests/ on
sys.path or imports one of the tests' helper modules (what they share with the tests lives in the
package or beside the scripts, and the tests import it from there)."""

from __future__ import annotations

import ast
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TESTS = ROOT / "tests"


def tracked_python_outside_tests() -> list[Path]:
    out = subprocess.run(["git", "ls-files", "*.py"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return [ROOT / line for line in out.split() if not line.startswith("tests/")]


def is_sys_path_change(node: ast.AST) -> bool:
    return (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
            and node.func.attr in ("insert", "append") and ast.unparse(node.func.value) == "sys.path")


def test_no_code_outside_tests_imports_from_tests():
    helpers = {p.stem for p in TESTS.glob("*.py")}
    files = tracked_python_outside_tests()
    assert len(files) > 50 and ROOT / "scripts" / "soak.py" in files
    wrong = []
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names = [node.module]
            for name in names:
                if name.split(".")[0] in helpers | {"tests"}:
                    wrong.append(f"{path.relative_to(ROOT)}:{node.lineno} imports {name}")
            if is_sys_path_change(node) and "tests" in ast.unparse(node):
                wrong.append(f"{path.relative_to(ROOT)}:{node.lineno} puts tests/ on sys.path")
    assert not wrong, "\n".join(wrong)
