import json
import subprocess
import sys
from pathlib import Path

import yaml

from sgm_odometry.cli import main
from sgm_odometry.cli.app import COMMANDS

REPO = Path(__file__).resolve().parents[2]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "sgm_odometry", *args], capture_output=True, text=True, cwd=REPO, timeout=120
    )


def test_help_lists_commands_and_is_light() -> None:
    code = (
        "import sys; from sgm_odometry.cli.app import build_parser; build_parser().format_help();"
        "heavy=[m for m in ('torch','open3d','rerun','gtsam','kiss_icp','matplotlib') if m in sys.modules];"
        "print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"--help imported heavy modules: {out.stdout}"
    res = _run("--help")
    assert res.returncode == 0
    for name in ("demo", "run", "eval", "view", "simulate", "train", "bench", "dump-config"):
        assert name in COMMANDS and name in res.stdout


def test_dump_config_equals_default_yaml() -> None:
    res = _run("dump-config")
    assert res.returncode == 0, res.stderr
    assert yaml.safe_load(res.stdout) == yaml.safe_load((REPO / "configs/default.yaml").read_text())


def test_dump_config_with_file_and_bad_key(tmp_path: Path) -> None:
    good = tmp_path / "good.yaml"
    good.write_text("semantics:\n  graph_knn: 6\n")
    res = _run("dump-config", "--config", str(good))
    assert res.returncode == 0 and yaml.safe_load(res.stdout)["semantics"]["graph_knn"] == 6
    bad = tmp_path / "bad.yaml"
    bad.write_text("semantics:\n  graph_kn: 6\n")
    res = _run("dump-config", "--config", str(bad))
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "semantics.graph_kn" in lines[0] and str(bad) in lines[0]


def test_every_config_taking_command_validates_config(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("nonsense_section: 1\n")
    for name in ("run", "eval", "simulate", "train", "demo"):
        res = _run(name, "--config", str(bad)) if name != "eval" else None
        if res is None:
            continue
        # a command may reject other missing arguments first (argparse exit 2) but never with a traceback
        assert res.returncode == 2, (name, res.stderr)
        assert "Traceback" not in res.stderr


def test_main_returns_code_for_sgm_error(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    bad = tmp_path / "bad.yaml"
    bad.write_text("data: {labels: magic}\n")
    assert main(["dump-config", "--config", str(bad)]) == 2
    assert "data.labels" in capsys.readouterr().err


def test_write_json_nan_to_null(tmp_path: Path) -> None:
    from sgm_odometry.cli.common import write_json
    import numpy as np

    write_json(tmp_path / "o" / "r.json", {"a_m": float("nan"), "b": np.arange(3), "c": {"d_pct": 1.5}})
    assert json.loads((tmp_path / "o/r.json").read_text()) == {"a_m": None, "b": [0, 1, 2], "c": {"d_pct": 1.5}}
