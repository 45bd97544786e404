"""``sgm-odometry cache``: list the training caches, prune the stale ones."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from sgm_odometry.cache_store import BUILDING_S, list_caches, prunable
from sgm_odometry.cli.app import main
from sgm_odometry.datasets.synthetic import simulator_code_hash


def _folder(path: Path, meta_name: str | None, source: dict | None, age_s: float = 2 * BUILDING_S) -> Path:
    path.mkdir(parents=True)
    (path / "images.npy").write_bytes(b"\0" * 1000)
    if meta_name is not None:
        (path / meta_name).write_text(json.dumps({"source": source}) if source is not None else "{broken")
    old = time.time() - age_s
    for p in (*path.iterdir(), path):
        os.utime(p, (old, old))
    return path


def _tree(root: Path) -> dict[str, Path]:
    seg, inst = root / "segmentation", root / "instances"
    now = simulator_code_hash()
    return {
        "current": _folder(seg / "simulate-00-aaaa", "meta.json", {"kind": "simulate", "simulator_code": now}),
        "stale": _folder(seg / "simulate-00-bbbb", "meta.json", {"kind": "simulate", "simulator_code": "0ld"}),
        "kitti": _folder(seg / "kitti-00-cccc", "meta.json", {"kind": "kitti", "root": "/data"}),
        "broken": _folder(seg / "simulate-01-dddd", "meta.json", None),
        "building": _folder(seg / "simulate-02-eeee", None, None, age_s=10.0),
        "inst_stale": _folder(inst / "0123456789abcdef", "source.json", {"kind": "simulate", "simulator_code": "0ld"}),
        "inst_current": _folder(inst / "fedcba9876543210", "source.json", {"kind": "simulate", "simulator_code": now}),
    }


def test_caches_are_told_apart_by_their_simulator(tmp_path: Path) -> None:
    t = _tree(tmp_path)
    status = {e.path: e.status for e in list_caches(tmp_path)}
    assert status == {t["current"]: "current", t["stale"]: "stale", t["kitti"]: "current", t["broken"]: "unreadable",
                      t["building"]: "building", t["inst_stale"]: "stale", t["inst_current"]: "current"}
    assert {e.path for e in prunable(list_caches(tmp_path))} == {t["stale"], t["broken"], t["inst_stale"]}
    assert all(e.size_bytes >= 1000 for e in list_caches(tmp_path))


def test_cli_prune_removes_only_stale_and_broken_folders(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    t = _tree(tmp_path)
    assert main(["cache", "--root", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "stale: 2 folders" in out and "--prune` removes" in out
    assert all(p.is_dir() for p in t.values())  # listing removes nothing
    assert main(["cache", "--root", str(tmp_path), "--prune", "--json", str(tmp_path / "c.json")]) == 0
    assert "removed 3 folders" in capsys.readouterr().out
    kept = {k for k, p in t.items() if p.is_dir()}
    assert kept == {"current", "kitti", "building", "inst_current"}
    assert len(json.loads((tmp_path / "c.json").read_text())["removed"]) == 3
    assert main(["cache", "--root", str(tmp_path), "--clear"]) == 0
    assert {k for k, p in t.items() if p.is_dir()} == {"building"}  # a training may be filling it


def test_cli_on_a_missing_root_says_so(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["cache", "--root", str(tmp_path / "none")]) == 0
    assert "no training caches" in capsys.readouterr().out


def test_a_folder_that_cannot_be_removed_is_reported(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    import shutil

    from sgm_odometry.cache_store import remove_caches

    t = _tree(tmp_path)
    monkeypatch.setattr(shutil, "rmtree", lambda *a, **k: None)  # e.g. no write permission on the parent
    freed, failed = remove_caches(prunable(list_caches(tmp_path)))
    assert freed == 0 and set(failed) == {t["stale"], t["broken"], t["inst_stale"]}
