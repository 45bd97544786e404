"""RerunLogger: a small synthetic run is written to an .rrd and read back with rerun 0.41's RrdReader."""

from __future__ import annotations

import inspect
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sgm_odometry.config import VizConfig, load_config
from sgm_odometry.errors import RunError
from sgm_odometry.viz import FrameLogger, NullLogger, RerunLogger
from sgm_odometry.viz.recording_info import summarize_recording
from tests.viz.conftest import TRAIN_IDS, log_synthetic_run, pose

rr_chunk = pytest.importorskip("rerun.chunk")

REPO = Path(__file__).resolve().parents[2]


def _rows(rrd: Path, entity: str, column: str) -> list[tuple[int | None, object]]:
    """(frame or None for static, value) of every row of ``entity`` that has ``column``, in frame order."""
    out: list[tuple[int | None, object]] = []
    for chunk in rr_chunk.RrdReader(rrd).stream():
        if chunk.entity_path != entity:
            continue
        rb = chunk.to_record_batch()
        if column not in rb.schema.names:
            continue
        frames = rb.column("frame").to_pylist() if "frame" in rb.schema.names else [None] * rb.num_rows
        out.extend(zip(frames, rb.column(column).to_pylist()))
    return sorted(out, key=lambda r: -1 if r[0] is None else r[0])


@pytest.fixture(scope="module")
def synthetic_rrd(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("viz") / "recording.rrd"
    with RerunLogger(path, recording_name="synthetic", config=VizConfig(max_points_per_scan=5000)) as logger:
        log_synthetic_run(logger, n_frames=5, n_points=30000)
    return path


def test_recording_exists_and_holds_every_entity(synthetic_rrd: Path) -> None:
    assert synthetic_rrd.stat().st_size > 50_000  # five scans of 5000 points are far more than headers
    info = summarize_recording(synthetic_rrd)
    assert info.application_id == "sgm_odometry"
    assert info.n_views == 4  # 3D map, two time series, text log
    assert list(info.frames) == [0, 1, 2, 3, 4]
    per_frame = {
        "/world/ego": [0, 1, 2, 3, 4],
        "/world/ego/lidar/scan": [0, 1, 2, 3, 4],
        "/world/ego/lidar/instances/centroids": [0, 1, 2, 3, 4],
        "/world/ego/lidar/instances/boxes": [0, 1, 2, 3, 4],
        "/world/ego/lidar/instances/graph": [0, 1, 2, 3, 4],
        "/world/matches": [1, 2, 3, 4],
        "/world/trajectory/odometry/block_00000": [0, 1, 2, 3, 4],
        "/world/trajectory/optimized": [4],
        "/world/loops/accepted/block_00000": [4],
        "/world/loops/rejected/block_00000": [4],
        "/stats/times/total_ms": [0, 1, 2, 3, 4],
        "/stats/counts/instances": [0, 1, 2, 3, 4],
        "/log/loops": [4],
        "/log/events": [0, 1, 2, 3, 4],
    }
    for entity, frames in per_frame.items():
        assert entity in info.entities, f"{entity} missing; have {sorted(info.entities)}"
        assert list(info.entities[entity].frames) == frames, entity
    for static in ("/world", "/world/ego/lidar", "/world/trajectory/ground_truth"):
        assert info.entities[static].static_rows >= 1, static
    assert "AnnotationContext:context" in info.entities["/world"].components
    # NaN scalars are skipped, not logged
    assert not any("nan" in e for e in info.entities)


def test_scan_in_lidar_frame_downsampled_with_train_ids(synthetic_rrd: Path) -> None:
    rows = _rows(synthetic_rrd, "/world/ego/lidar/scan", "Points3D:positions")
    ids = _rows(synthetic_rrd, "/world/ego/lidar/scan", "Points3D:class_ids")
    assert [f for f, _ in rows] == [0, 1, 2, 3, 4]
    for (_, pts), (_, cls) in zip(rows, ids):
        pts_a = np.asarray(pts)
        assert 0 < len(pts_a) <= 5000
        # points stay in the sensor frame (|x|, |y| <= 30 m), the pose lives on world/ego
        assert np.abs(pts_a[:, :2]).max() <= 30.0
        assert set(np.unique(cls)) <= set(TRAIN_IDS.tolist())  # raw 252 moving-car -> train 1 car, etc.
        assert 1 in set(cls)
    # the ego transform is the pose itself (parent_from_child), translation per frame
    tr = _rows(synthetic_rrd, "/world/ego", "Transform3D:translation")
    temporal = [(f, v) for f, v in tr if f is not None]
    assert [f for f, _ in temporal] == [0, 1, 2, 3, 4]
    for f, v in temporal:
        np.testing.assert_allclose(np.asarray(v).reshape(3), pose(f)[:3, 3], atol=1e-5)
    from scipy.spatial.transform import Rotation

    quats = [(f, v) for f, v in _rows(synthetic_rrd, "/world/ego", "Transform3D:quaternion") if f is not None]
    for f, q in quats:
        R = Rotation.from_quat(np.asarray(q).reshape(4)).as_matrix()
        np.testing.assert_allclose(R, pose(f)[:3, :3], atol=1e-6)
    relation = _rows(synthetic_rrd, "/world/ego", "Transform3D:relation")
    assert relation and all(v == [1] for f, v in relation if f is not None)  # 1 = ParentFromChild


def test_annotation_context_has_semantic_kitti_train_classes(synthetic_rrd: Path) -> None:
    from sgm_odometry.labelmap import semantic_kitti

    ((_, (ctx,)),) = _rows(synthetic_rrd, "/world", "AnnotationContext:context")  # one static row, one instance
    by_id = {c["class_id"]: c["class_description"]["info"] for c in ctx}
    assert sorted(by_id) == list(range(20))
    assert by_id[1]["label"] == "car" and by_id[9]["label"] == "road"
    lm = semantic_kitti()
    r, g, b = lm.raw_colors_rgb[40]  # road
    assert by_id[9]["color"] == (r << 24) | (g << 16) | (b << 8) | 0xFF


def test_trajectory_is_appended_in_blocks_not_relogged(tmp_path: Path) -> None:
    path = tmp_path / "blocks.rrd"
    with RerunLogger(path, config=VizConfig(trajectory_block_frames=3, max_points_per_scan=0)) as logger:
        for f in range(8):
            logger.log_odometry_pose(f, pose(f))
    info = summarize_recording(path)
    blocks = sorted(e for e in info.entities if e.startswith("/world/trajectory/odometry/"))
    assert blocks == [f"/world/trajectory/odometry/block_{k:05d}" for k in range(3)]
    chain = []
    for k, block in enumerate(blocks):
        rows = _rows(path, block, "LineStrips3D:strips")
        last = np.asarray(rows[-1][1][0])
        assert len(last) <= 4  # 3 frames + the previous block's last point
        assert max(len(np.asarray(r[1][0])) for r in rows) <= 4
        chain.extend(last if k == 0 else last[1:])
    # the blocks join into the full trajectory, in order, without gaps
    np.testing.assert_allclose(np.asarray(chain), np.stack([pose(f)[:3, 3] for f in range(8)]), atol=1e-5)


def test_scan_every_n_frames_clears_skipped_frames(tmp_path: Path) -> None:
    path = tmp_path / "every2.rrd"
    pts = np.random.default_rng(1).normal(size=(500, 3))
    with RerunLogger(path, config=VizConfig(scan_every_n_frames=2, max_points_per_scan=100)) as logger:
        for f in range(5):
            logger.log_frame(f, pose(f), pts)  # no labels
    with_points = [f for f, v in _rows(path, "/world/ego/lidar/scan", "Points3D:positions")]
    cleared = [f for f, v in _rows(path, "/world/ego/lidar/scan", "Clear:is_recursive")]
    assert with_points == [0, 2, 4] and cleared == [1, 3]
    sizes = [len(v) for _, v in _rows(path, "/world/ego/lidar/scan", "Points3D:positions")]
    assert all(0 < s <= 100 for s in sizes)


def test_stale_instances_and_matches_are_cleared_on_a_new_frame(tmp_path: Path) -> None:
    path = tmp_path / "stale.rrd"
    with RerunLogger(path) as logger:
        logger.log_odometry_pose(0, pose(0))
        logger.log_instances(0, np.zeros((2, 3)), np.array([0, 1]), ("car", "pole"))
        logger.log_matches(0, np.zeros((1, 3)), np.ones((1, 3)))
        logger.log_odometry_pose(1, pose(1))  # nothing for frame 1: fallback frame
        logger.log_odometry_pose(2, pose(2))
        logger.log_instances(2, np.ones((1, 3)), np.array([1]), ("car", "pole"))
    assert [f for f, _ in _rows(path, "/world/ego/lidar/instances", "Clear:is_recursive")] == [1]
    assert [f for f, _ in _rows(path, "/world/matches", "Clear:is_recursive")] == [1]
    ids = _rows(path, "/world/ego/lidar/instances/centroids", "Points3D:class_ids")
    assert ids == [(0, [1, 18]), (2, [18])]  # instance class names -> train ids (car 1, pole 18)


def test_no_file_until_first_log_and_verbs_after_close_ignored(tmp_path: Path) -> None:
    path = tmp_path / "lazy.rrd"
    logger = RerunLogger(path)
    assert not path.exists()  # no IO in the constructor
    logger.close()
    assert not path.exists()
    logger.log_odometry_pose(0, pose(0))  # ignored after close
    assert not path.exists()
    with pytest.raises(RunError, match="does not exist"):
        RerunLogger(tmp_path / "missing" / "r.rrd").log_odometry_pose(0, pose(0))


def test_bad_inputs_raise_value_error(tmp_path: Path) -> None:
    with RerunLogger(tmp_path / "bad.rrd") as logger:
        with pytest.raises(ValueError, match="points_xyz"):
            logger.log_frame(0, np.eye(4), np.zeros((5, 2)))
        with pytest.raises(ValueError, match="semantic_raw"):
            logger.log_frame(0, np.eye(4), np.zeros((5, 3)), np.zeros(4, dtype=np.uint16))
        with pytest.raises(ValueError, match="pose"):
            logger.log_odometry_pose(0, np.full((4, 4), np.nan))
        with pytest.raises(ValueError, match="class_names"):
            logger.log_instances(0, np.zeros((2, 3)), np.array([0, 5]), ("car",))
        with pytest.raises(ValueError, match="edges"):
            logger.log_instances(0, np.zeros((2, 3)), np.array([0, 0]), ("car",), edges=np.array([[0, 2]]))
        with pytest.raises(ValueError, match="same shape"):
            logger.log_matches(0, np.zeros((2, 3)), np.zeros((3, 3)))
        with pytest.raises(ValueError, match="N, 4, 4"):
            logger.log_optimized_trajectory(0, np.zeros((3, 4)))
        with pytest.raises(ValueError, match="not a number"):
            logger.log_scalars(0, {"x": "abc"})  # type: ignore[dict-item]


def test_both_loggers_satisfy_the_protocol_with_the_same_signatures() -> None:
    assert isinstance(NullLogger(), FrameLogger)
    assert isinstance(RerunLogger("unused.rrd"), FrameLogger)
    verbs = [n for n, v in vars(FrameLogger).items() if callable(v) and not n.startswith("_")]
    assert {"log_frame", "log_instances", "log_matches", "log_optimized_trajectory", "log_loop", "log_scalars", "close"} <= set(verbs)
    for cls in (NullLogger, RerunLogger):
        for name in verbs:
            want = list(inspect.signature(getattr(FrameLogger, name)).parameters)
            got = list(inspect.signature(getattr(cls, name)).parameters)
            assert got == want, (cls.__name__, name, got, want)


def test_null_logger_accepts_everything_and_does_not_import_rerun() -> None:
    code = (
        "import sys; from sgm_odometry.viz import NullLogger; from tests.viz.conftest import log_synthetic_run;"
        "lg = NullLogger(); log_synthetic_run(lg, n_frames=2, n_points=10); lg.close();"
        "print('rerun' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_viz_config_stage_is_strict() -> None:
    assert load_config().viz.max_points_per_scan == VizConfig().max_points_per_scan
    from sgm_odometry.config import config_from_dict
    from sgm_odometry.errors import ConfigError

    with pytest.raises(ConfigError, match="viz.max_points"):
        config_from_dict({"viz": {"max_points": 5}})
    with pytest.raises(ConfigError, match="viz.scan_every_n_frames"):
        config_from_dict({"viz": {"scan_every_n_frames": 0}})


def test_spawn_without_display_records_to_file_only(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog) -> None:  # type: ignore[no-untyped-def]
    for k in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(k, raising=False)
    path = tmp_path / "spawn.rrd"
    with caplog.at_level("WARNING"), RerunLogger(path, spawn=True) as logger:
        logger.log_odometry_pose(0, pose(0))
    assert "not spawning" in caplog.text
    assert list(summarize_recording(path).frames) == [0]


def test_make_logger_and_grouped_scalar_names(tmp_path: Path) -> None:
    from sgm_odometry.viz import make_logger

    assert isinstance(make_logger(None), NullLogger)
    path = tmp_path / "m.rrd"
    logger = make_logger(path, VizConfig(), recording_name="x")
    assert isinstance(logger, RerunLogger) and not path.exists()
    logger.log_scalars(0, {"time/icp_ms": 3.0, "count/instances": 7, "weird name!": 1})
    logger.close()
    ents = set(summarize_recording(path).entities)
    assert {"/stats/times/time/icp_ms", "/stats/counts/count/instances", "/stats/counts/weird_name"} <= ents


def test_rerun_cli_verifies_the_recording(synthetic_rrd: Path) -> None:
    """`rerun rrd verify` (the SDK's own checker) loads and interprets every chunk of the file."""
    from sgm_odometry.viz.playback import rerun_executable

    res = subprocess.run(
        [str(rerun_executable()), "rrd", "verify", str(synthetic_rrd)], capture_output=True, text=True, timeout=60
    )
    assert res.returncode == 0, res.stderr
    assert "1 file verified without error" in res.stdout + res.stderr


def test_quaternion_of_rotation_matches_scipy_including_half_turns() -> None:
    from scipy.spatial.transform import Rotation

    from sgm_odometry.viz.rerun_logger import _quat_xyzw

    rots = list(Rotation.random(50, random_state=3).as_matrix())
    rots += [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0]), np.eye(3)]
    for R in rots:
        q = _quat_xyzw(R)
        ref = Rotation.from_matrix(R).as_quat()
        assert min(np.abs(q - ref).max(), np.abs(q + ref).max()) < 1e-9


def test_append_continues_the_same_recording_in_part_files(tmp_path: Path) -> None:
    from sgm_odometry.viz.playback import recording_parts, screenshot_command

    path = tmp_path / "recording.rrd"
    cfg = VizConfig(trajectory_block_frames=2, max_points_per_scan=0)
    with RerunLogger(path, config=cfg, append=True) as logger:  # nothing to continue: plain file
        for f in range(3):
            logger.log_odometry_pose(f, pose(f))
    assert logger.written_path == path
    for start in (3, 5):  # two resumes
        with RerunLogger(path, config=cfg, append=True) as logger:
            for f in range(start, start + 2):
                logger.log_odometry_pose(f, pose(f))
    assert recording_parts(path) == [path, tmp_path / "recording.part1.rrd", tmp_path / "recording.part2.rrd"]
    first = summarize_recording(path, include_parts=False)
    info = summarize_recording(path)
    assert info.recording_id == first.recording_id  # one recording: the viewer merges the parts
    assert list(info.frames) == list(range(7))
    assert list(info.entities["/world/ego"].frames) == list(range(7))
    blocks = sorted(e.rsplit("/", 1)[1] for e in info.entities if e.startswith("/world/trajectory/odometry/"))
    assert blocks == ["block_00000", "block_00001", "part1_block_00000", "part2_block_00000"]
    assert screenshot_command(path, tmp_path / "s.png")[-3:] == [str(p) for p in recording_parts(path)]


def test_run_killed_hard_leaves_a_readable_recording(tmp_path: Path) -> None:
    path = tmp_path / "killed.rrd"
    code = (
        "import os, signal, time, numpy as np; from sgm_odometry.viz import RerunLogger; from tests.viz.conftest import pose\n"
        f"lg = RerunLogger({str(path)!r})\n"
        "for f in range(60):\n"
        "    lg.log_frame(f, pose(f), np.zeros((100, 3)))\n"
        "    time.sleep(0.01)\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert res.returncode == -9, res.stderr
    with pytest.warns(Warning, match="footer"):
        info = summarize_recording(path)
    frames = info.entities["/world/ego/lidar/scan"].frames
    assert len(frames) >= 30 and list(frames) == list(range(len(frames)))  # a prefix of the run, no holes
