"""Playback: finding a run's recording, clear errors, `sgm-odometry view`, and a headless screenshot that renders."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sgm_odometry.errors import DataError, RunError
from sgm_odometry.viz import RerunLogger
from sgm_odometry.viz.playback import ViewerError, find_recording, render_screenshot
from tests.viz.conftest import log_synthetic_run

REPO = Path(__file__).resolve().parents[2]
FIXTURES = REPO / "tests" / "fixtures"


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "sgm_odometry", *args], capture_output=True, text=True, cwd=REPO, timeout=180
    )


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("run")
    with RerunLogger(d / "recording.rrd") as logger:
        log_synthetic_run(logger, n_frames=3, n_points=2000)
    return d


def test_find_recording_in_run_dir_and_file(run_dir: Path, tmp_path: Path) -> None:
    assert find_recording(run_dir) == run_dir / "recording.rrd"
    assert find_recording(run_dir / "recording.rrd") == run_dir / "recording.rrd"
    single = tmp_path / "single"
    single.mkdir()
    (single / "other.rrd").write_bytes((run_dir / "recording.rrd").read_bytes())
    assert find_recording(single) == single / "other.rrd"


def test_find_recording_errors(run_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(RunError, match="no such run directory"):
        find_recording(tmp_path / "nope")
    with pytest.raises(RunError, match="--no-rerun"):
        find_recording(tmp_path)  # empty folder
    (tmp_path / "a.rrd").write_bytes(b"RRF2xxxx")
    (tmp_path / "b.rrd").write_bytes(b"RRF2xxxx")
    with pytest.raises(RunError, match="several recordings"):
        find_recording(tmp_path)
    text = tmp_path / "poses.txt"
    text.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(DataError, match="not a rerun recording"):
        find_recording(text)
    empty = tmp_path / "empty.rrd"
    empty.write_bytes(b"")
    with pytest.raises(DataError, match="empty recording"):
        find_recording(empty)


def test_view_cli_errors_are_one_line(tmp_path: Path) -> None:
    bogus = tmp_path / "bogus.rrd"
    bogus.write_text("hello\n")
    for target, needle in ((tmp_path / "missing", "no such run directory"), (bogus, "not a rerun recording")):
        res = _cli("view", str(target))
        assert res.returncode == 2, res.stderr
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0] and "Traceback" not in res.stderr


def test_view_summary_json(run_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "view.json"
    res = _cli("view", str(run_dir), "--summary", "--json", str(out))
    assert res.returncode == 0, res.stderr
    assert "/world/ego/lidar/scan" in res.stdout
    payload = json.loads(out.read_text())
    assert payload["frames"] == 3 and payload["blueprint_views"] == 4
    assert payload["entities"]["/world/ego/lidar/scan"]["frames"] == 3
    assert payload["recording"].endswith("recording.rrd") and payload["screenshot"] is None


def test_view_without_display_says_what_to_do(run_dir: Path) -> None:
    import os

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")}
    res = subprocess.run(
        [sys.executable, "-m", "sgm_odometry", "view", str(run_dir)],
        capture_output=True, text=True, cwd=REPO, timeout=60, env=env,
    )
    assert res.returncode == 2
    assert "--screenshot" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def _kitti_mini_recording(path: Path) -> None:
    """Two real (sparse) SemanticKITTI seq 07 frames from the committed fixture, at their GT poses."""
    from sgm_odometry.datasets.kitti import KittiDataset

    ds = KittiDataset(FIXTURES / "kitti_mini", "07")
    gt = ds.gt_poses_lidar()
    assert gt is not None
    with RerunLogger(path, recording_name="kitti_mini 07") as logger:
        logger.log_reference_trajectory(gt)
        for scan in ds:
            logger.log_frame(scan.frame_index, gt[scan.frame_index], scan.xyz, scan.semantic_raw, scan.timestamp_s)
            logger.log_scalars(scan.frame_index, {"points": len(scan), "load_ms": 1.0})


def test_headless_screenshot_renders_the_scan(tmp_path: Path) -> None:
    """`sgm-odometry view RRD --screenshot PNG` renders without a display (rerun --headless, Vulkan llvmpipe)."""
    from matplotlib.image import imread

    from sgm_odometry.labelmap import semantic_kitti

    rrd = tmp_path / "recording.rrd"
    _kitti_mini_recording(rrd)
    png = tmp_path / "shot.png"
    try:
        render_screenshot(rrd, png, window_size=(800, 500), timeout_s=150)
    except ViewerError as err:
        if "Vulkan" in str(err):
            pytest.skip(f"headless rerun viewer cannot render here: {err}")
        raise
    img = imread(png)
    assert img.ndim == 3 and img.shape[0] >= 500 and img.shape[1] >= 800
    rgb = np.round(img[..., :3] * 255).astype(np.int16)
    # not blank: many distinct colours, and the 3D view shows scan points in SemanticKITTI colours
    assert len(np.unique(rgb.reshape(-1, 3), axis=0)) > 200
    lm = semantic_kitti()
    view = rgb[: rgb.shape[0] * 9 // 10, : rgb.shape[1] * 3 // 5]  # the map view: left 3/5, above the time panel
    hits = {}
    for name in ("road", "building", "vegetation", "sidewalk"):
        colour = np.array(lm.raw_colors_rgb[lm.raw_id(name)], dtype=np.int16)
        hits[name] = int((np.abs(view - colour).max(axis=-1) <= 12).sum())
    assert sum(v > 20 for v in hits.values()) >= 2, f"too few class-coloured pixels in the 3D view: {hits}"


def _class_pixels(png: Path) -> int:
    from matplotlib.image import imread

    from sgm_odometry.labelmap import semantic_kitti

    rgb = np.round(imread(png)[..., :3] * 255).astype(np.int16)
    view = rgb[: rgb.shape[0] * 9 // 10, : rgb.shape[1] * 3 // 5]
    lm = semantic_kitti()
    colour = np.array(lm.raw_colors_rgb[40], dtype=np.int16)  # road
    return int((np.abs(view - colour).max(axis=-1) <= 12).sum())


def test_screenshot_frame_selection_and_resume_parts(tmp_path: Path) -> None:
    """--frame picks the time shown; the parts of a resumed run are loaded together before the screenshot."""
    from sgm_odometry.config import VizConfig
    from tests.viz.conftest import pose

    rrd = tmp_path / "recording.rrd"
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-20, 20, 4000), rng.uniform(-20, 20, 4000), np.zeros(4000)])
    road = np.full(4000, 40, dtype=np.uint16)
    with RerunLogger(rrd, config=VizConfig(point_radius_ui=3.0)) as logger:
        logger.log_frame(0, pose(0), pts, road)  # frame 0: a road scan
    with RerunLogger(rrd, config=VizConfig(max_points_per_scan=0), append=True) as logger:
        logger.log_frame(1, pose(1), pts, road)  # frame 1 (a resumed part): no scan logged, cleared
    assert (tmp_path / "recording.part1.rrd").is_file()
    at0, last = tmp_path / "f0.png", tmp_path / "last.png"
    try:
        render_screenshot(tmp_path, at0, window_size=(800, 500), frame=0)
    except ViewerError as err:
        if "Vulkan" in str(err):
            pytest.skip(f"headless rerun viewer cannot render here: {err}")
        raise
    res = _cli("view", str(tmp_path), "--screenshot", str(last), "--window-size", "800x500")
    assert res.returncode == 0, res.stderr
    assert _class_pixels(at0) > 500, "frame 0 should show the road scan"
    assert _class_pixels(last) == 0, "the last frame (from the resumed part) has no scan"
