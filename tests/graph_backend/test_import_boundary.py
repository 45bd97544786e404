"""graph_backend must depend on gtsam, numpy and the standard library only (never on sgm_odometry)."""

import ast
import subprocess
import sys
from pathlib import Path

PKG = Path(__file__).resolve().parents[2] / "graph_backend"
ALLOWED = {"gtsam", "numpy", "graph_backend"}


def _imported_top_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    mods: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            mods.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            mods.add(node.module.split(".")[0])
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in (
            "import_module",
            "__import__",
        ):
            mods.add("<dynamic import>")
    return mods


def test_graph_backend_imports_only_gtsam_numpy_stdlib() -> None:
    files = sorted(PKG.rglob("*.py"))
    assert len(files) >= 4, f"expected the graph_backend modules under {PKG}"
    bad = {}
    for f in files:
        extra = {m for m in _imported_top_modules(f) if m not in ALLOWED and m not in sys.stdlib_module_names}
        if extra:
            bad[f.name] = sorted(extra)
    assert not bad, f"graph_backend may import only gtsam, numpy and the stdlib: {bad}"


def test_scanner_catches_forbidden_import(tmp_path: Path) -> None:
    f = tmp_path / "m.py"
    f.write_text("import numpy\nfrom sgm_odometry.geometry import se3\ndef g():\n    import torch\n")
    assert _imported_top_modules(f) == {"numpy", "sgm_odometry", "torch"}


def test_importing_graph_backend_loads_no_sgm_odometry() -> None:
    code = "import sys, graph_backend; print(sorted(m for m in sys.modules if m.split('.')[0] in ('sgm_odometry', 'torch')))"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=PKG.parent, capture_output=True, text=True, check=True, timeout=60
    )
    assert out.stdout.strip() == "[]", out.stdout
