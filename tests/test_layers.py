"""Import boundaries from DESIGN.md: heavy dependencies stay inside their owners; layers import downwards."""

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# heavy module -> package paths (relative to the repo) allowed to import it
OWNERS = {
    "torch": ("sgm_odometry/matching", "sgm_odometry/segmentation"),
    "rerun": ("sgm_odometry/viz",),
    "gtsam": ("graph_backend",),
    "numba": ("sgm_odometry/semantics", "sgm_odometry/registration/_planar_kernels.py", "sgm_odometry/numba_threads.py",
              "sgm_odometry/simulation/_texture_kernel.py", "sgm_odometry/segmentation/_kernels.py"),
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


def _py_files(*roots: str) -> list[Path]:
    return [p for r in roots for p in (REPO / r).rglob("*.py")]


def test_heavy_imports_stay_with_their_owner() -> None:
    offenders = []
    for path in _py_files("sgm_odometry", "graph_backend"):
        rel = path.relative_to(REPO).as_posix()
        for mod in _imports(path) & set(OWNERS):
            if not rel.startswith(OWNERS[mod]):
                offenders.append(f"{rel} imports {mod}")
    assert not offenders, offenders


def test_graph_backend_is_standalone() -> None:
    bad = [p.name for p in _py_files("graph_backend") if "sgm_odometry" in _imports(p)]
    assert not bad


def test_low_layers_do_not_import_high_layers() -> None:
    low = ("geometry", "io", "types.py", "errors.py", "labelmap.py")
    high = {"datasets", "semantics", "matching", "registration", "loop_closure", "pipeline", "viz", "cli", "simulation"}
    offenders = []
    for path in _py_files("sgm_odometry"):
        rel = path.relative_to(REPO / "sgm_odometry").as_posix()
        if not rel.startswith(low):
            continue
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("sgm_odometry."):
                if node.module.split(".")[1] in high:
                    offenders.append(f"{rel}: {node.module}")
    assert not offenders, offenders
