"""End to end on a short simulated sequence: outputs, fallback reasons, faults midway, resume."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import numpy as np
import pytest

from sgm_odometry.config import Config, config_from_dict
from sgm_odometry.datasets.kitti import KittiDataset
from sgm_odometry.errors import RunError
from sgm_odometry.io.poses import read_kitti_poses
from sgm_odometry.runner import run_sequence

N_FRAMES = 14


@pytest.fixture(scope="module")
def sim_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from sgm_odometry.simulation import LidarSimulator, make_route, write_sequence

    root = tmp_path_factory.mktemp("sim")
    route = make_route("test", None, frames=N_FRAMES, seed=3)
    write_sequence(LidarSimulator(route, seed=3), root, "00")
    return root


def _stats(run_dir: Path) -> list[dict[str, str]]:
    with (run_dir / "stats.csv").open(newline="") as fh:
        return list(csv.DictReader(fh))


def _gt_rel(ds: KittiDataset, frames: np.ndarray) -> np.ndarray:
    gt = ds.gt_poses_lidar()[frames]
    return np.linalg.inv(gt[0]) @ gt


def test_run_writes_valid_outputs_and_tracks(sim_root: Path, tmp_path: Path) -> None:
    ds = KittiDataset(sim_root, "00")
    s = run_sequence(ds, Config(), tmp_path / "run")
    assert s.frames == N_FRAMES and not s.interrupted
    for name in ("config.yaml", "odometry_kitti.txt", "odometry_lidar_kitti.txt", "odometry_tum.txt", "poses_kitti.txt",
                 "stats.csv", "loops.csv", "summary.json"):
        assert (s.run_dir / name).is_file(), name
    cam = read_kitti_poses(s.run_dir / "odometry_kitti.txt")
    assert len(cam) == N_FRAMES and cam.metadata["format"] == "kitti12"
    np.testing.assert_allclose(ds.calib.lidar_poses_from_camera(cam.poses), s.odometry_poses_lidar, atol=1e-9)
    err = np.linalg.norm(s.odometry_poses_lidar[:, :3, 3] - _gt_rel(ds, s.frame_indices)[:, :3, 3], axis=1)
    assert err.max() < 0.5, f"odometry drifted {err.max():.2f} m in {N_FRAMES} frames"
    rows = _stats(s.run_dir)
    assert len(rows) == N_FRAMES and rows[0]["reason"] == "first frame"
    assert all(r["path"] in ("deepsgm", "kiss_icp") and (r["path"] == "deepsgm" or r["reason"]) for r in rows)
    assert int(rows[3]["n_instances"]) > 0
    assert rows[-1]["keyframe"] in ("True", "1")  # the last frame is always a keyframe (checked for loops)


def test_refuses_existing_run_dir(sim_root: Path, tmp_path: Path) -> None:
    ds = KittiDataset(sim_root, "00")
    run_sequence(ds, Config(), tmp_path / "run", max_frames=2)
    with pytest.raises(RunError, match="--resume"):
        run_sequence(ds, Config(), tmp_path / "run", max_frames=2)


def test_corrupt_and_empty_scans_midway(sim_root: Path, tmp_path: Path) -> None:
    root = tmp_path / "data"
    shutil.copytree(sim_root, root)
    velo = root / "sequences/00/velodyne"
    (velo / "000005.bin").write_bytes(b"\0" * 20)  # truncated
    (velo / "000006.bin").write_bytes(b"")  # empty scan: valid file, no points
    (root / "sequences/00/labels/000006.label").write_bytes(b"")
    ds = KittiDataset(root, "00")
    s = run_sequence(ds, Config(), tmp_path / "run")
    assert s.frames_skipped == 1 and s.frames == N_FRAMES - 1
    rows = _stats(s.run_dir)
    assert [int(r["frame"]) for r in rows] == [f for f in range(N_FRAMES) if f != 5]
    traj = read_kitti_poses(s.run_dir / "odometry_lidar_kitti.txt", frame="lidar")
    assert traj.metadata["format"] == "kitti13" or len(traj) == N_FRAMES - 1
    err = np.linalg.norm(s.odometry_poses_lidar[-1, :3, 3] - _gt_rel(ds, s.frame_indices)[-1, :3, 3])
    assert err < 1.0, f"odometry lost after the faults: {err:.2f} m"


def test_no_labels_falls_back_to_kiss(sim_root: Path, tmp_path: Path) -> None:
    ds = KittiDataset(sim_root, "00", load_labels=False)
    s = run_sequence(ds, Config(), tmp_path / "run", max_frames=4)
    rows = _stats(s.run_dir)
    assert all(r["path"] == "kiss_icp" and r["n_instances"] == "0" for r in rows)
    assert "too few instances" in rows[2]["reason"] or "no matcher" in rows[2]["reason"]


def test_resume_continues_interrupted_run(sim_root: Path, tmp_path: Path) -> None:
    ds = KittiDataset(sim_root, "00")
    cfg = config_from_dict({"frontend": {"min_instances": 5}})
    full = run_sequence(ds, cfg, tmp_path / "full")
    part = run_sequence(ds, cfg, tmp_path / "part", max_frames=8)
    assert part.frames == 8
    with pytest.raises(RunError, match="another config"):
        run_sequence(ds, Config(), tmp_path / "part", resume=True)
    resumed = run_sequence(ds, cfg, tmp_path / "part", resume=True)
    assert resumed.frames == N_FRAMES
    np.testing.assert_array_equal(resumed.frame_indices, full.frame_indices)
    # the resumed run rebuilt KISS-ICP's local map from the recorded poses: same trajectory within a few cm
    d = np.linalg.norm(resumed.odometry_poses_lidar[:, :3, 3] - full.odometry_poses_lidar[:, :3, 3], axis=1)
    assert d.max() < 0.1, d
    assert len(_stats(resumed.run_dir)) == N_FRAMES


def _prefetch_cfg(**frontend: object) -> Config:
    return config_from_dict({"frontend": {"prefetch_worker": True, **frontend}, "loop_closure": {"worker_process": False}})


def test_prefetch_worker_gives_the_in_process_results(sim_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The front end in a worker process (scan loading, instances, matching, SVD ahead of registration) yields
    the same poses, paths and counts as in process; a corrupt scan midway is skipped by both alike."""
    import sgm_odometry.runner as runner

    monkeypatch.setattr(runner, "PREFETCH_MIN_FRAMES", 0)
    root = tmp_path / "data"
    shutil.copytree(sim_root, root)
    (root / "sequences/00/velodyne/000005.bin").write_bytes(b"\0" * 20)  # truncated
    ds = KittiDataset(root, "00")
    ref = run_sequence(ds, config_from_dict({"frontend": {"prefetch_worker": False}}), tmp_path / "ref")
    got = run_sequence(ds, _prefetch_cfg(), tmp_path / "worker")
    assert got.frames_skipped == ref.frames_skipped == 1
    np.testing.assert_array_equal(got.frame_indices, ref.frame_indices)
    np.testing.assert_allclose(got.odometry_poses_lidar, ref.odometry_poses_lidar, atol=1e-9)
    keys = ("frame", "path", "reason", "n_instances", "n_matches", "n_inliers", "keyframe", "loops_accepted")
    assert [[r[k] for k in keys] for r in _stats(got.run_dir)] == [[r[k] for k in keys] for r in _stats(ref.run_dir)]
    assert sum(r["path"] == "deepsgm" for r in _stats(got.run_dir)) > 0
    assert all(float(r["t_total_ms"]) > 0 and r["t_load_ms"] for r in _stats(got.run_dir))


def test_prefetch_worker_resumes_from_the_last_frame(sim_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import sgm_odometry.runner as runner

    monkeypatch.setattr(runner, "PREFETCH_MIN_FRAMES", 0)
    ds = KittiDataset(sim_root, "00")
    cfg = _prefetch_cfg(min_instances=5)
    run_sequence(ds, cfg, tmp_path / "part", max_frames=8)
    resumed = run_sequence(ds, cfg, tmp_path / "part", resume=True)
    rows = _stats(resumed.run_dir)
    assert resumed.frames == N_FRAMES and len(rows) == N_FRAMES
    # the worker warmed up on frame 7, so frame 8 was matched against it like any other frame
    assert rows[8]["reason"] != "first frame" and int(rows[8]["n_matches"]) > 0, rows[8]


def test_loop_closer_worker_reports_the_in_process_decisions(sim_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Loop closure in a worker process: same keyframes and the same (query, match, verdict) decisions as in
    process (here every keyframe is a candidate: min_frame_gap 2), the last ones collected at the end."""
    import sgm_odometry.runner as runner

    monkeypatch.setattr(runner, "PREFETCH_MIN_FRAMES", 0)
    ds = KittiDataset(sim_root, "00")
    lc = {"min_frame_gap": 2, "keyframe_distance_m": 1.0, "min_similarity": 0.0, "min_local_score": 0.0}
    ref = run_sequence(ds, config_from_dict({"frontend": {"prefetch_worker": False},
                                             "loop_closure": {**lc, "worker_process": False}}), tmp_path / "ref")
    got = run_sequence(ds, config_from_dict({"frontend": {"prefetch_worker": False},
                                             "loop_closure": {**lc, "worker_process": True}}), tmp_path / "worker")
    np.testing.assert_allclose(got.odometry_poses_lidar, ref.odometry_poses_lidar, atol=1e-9)
    assert [r["keyframe"] for r in _stats(got.run_dir)] == [r["keyframe"] for r in _stats(ref.run_dir)]

    def decisions(run_dir: Path) -> list[tuple[str, str, str, str]]:
        with (run_dir / "loops.csv").open(newline="") as fh:
            return sorted((r["query_frame"], r["match_frame"], r["accepted"], r["reason"]) for r in csv.DictReader(fh))

    want = decisions(ref.run_dir)
    assert len(want) > 0  # the settings make the short sequence verify candidates
    assert decisions(got.run_dir) == want
    assert got.loops_accepted == ref.loops_accepted


def test_motion_model_seed_when_it_agrees_with_the_instance_estimate(sim_root: Path, tmp_path: Path) -> None:
    """With seed_agree_* set, frames whose instance estimate agrees with KISS-ICP's prediction start ICP from
    the prediction (recorded in the reason) and end at the same optimum as ICP from the instance estimate."""
    ds = KittiDataset(sim_root, "00")
    ref = run_sequence(ds, config_from_dict({"frontend": {"seed_agree_translation_m": 0.0}}), tmp_path / "ref")
    got = run_sequence(
        ds, config_from_dict({"frontend": {"seed_agree_translation_m": 5.0, "seed_agree_rotation_deg": 30.0}}), tmp_path / "agree"
    )
    seeded = [r for r in _stats(got.run_dir) if r["path"] == "deepsgm" and "motion model" in r["reason"]]
    assert len(seeded) > 0
    assert not any("motion model" in r["reason"] for r in _stats(ref.run_dir))
    d = np.linalg.norm(got.odometry_poses_lidar[:, :3, 3] - ref.odometry_poses_lidar[:, :3, 3], axis=1)
    assert d.max() < 0.05, d


def test_skipped_scans_do_not_break_the_motion_model(sim_root: Path) -> None:
    """After a gap of unreadable scans the motion model spans the gap (prediction over 5 frames) and keeps the
    per-frame motion afterwards, not the whole gap's (which would overshoot the next scan by 4 frames)."""
    from sgm_odometry.pipeline import SlamPipeline

    ds = KittiDataset(sim_root, "00")
    pipe = SlamPipeline(config_from_dict({"frontend": {"use_matcher": False}}))
    for f in (0, 1, 2, 3, 4, 9):  # frames 5-8 unreadable
        res = pipe.process(ds.scan(f))
    gt = _gt_rel(ds, np.array([0, 1, 2, 3, 4, 9, 10]))
    per_frame_gt = float(np.linalg.norm((np.linalg.inv(gt[5]) @ gt[6])[:3, 3]))  # motion 9 -> 10
    assert per_frame_gt > 0.3  # the route moves enough for the check to mean something
    step = float(np.linalg.norm(pipe._kiss.last_delta()[:3, 3]))
    assert abs(step - per_frame_gt) < 0.25 * per_frame_gt, (step, per_frame_gt)
    err = np.linalg.norm(res.T_world_lidar[:3, 3] - gt[5][:3, 3])
    assert err < 0.3, f"the scan after the gap was registered {err:.2f} m off"


def test_keyframes_reuse_the_odometry_voxelisation_and_the_front_end_encoding(sim_root: Path) -> None:
    """The loop closer gets KISS-ICP's 0.5 m frame_downsample of the scan (stored cropped, not voxelised again)
    and the front end's matcher encoding of the scan's instances (not encoded again)."""
    from sgm_odometry.loop_closure import make_loop_closer
    from sgm_odometry.loop_closure.keyframes import downsample_scan
    from sgm_odometry.pipeline import SlamPipeline

    class CountingMatcher:
        def __init__(self) -> None:
            self.encoded = 0

        def encode_scene(self, instances, graph):  # noqa: ANN001
            self.encoded += 1
            return instances

        def match_encoded(self, enc_x, enc_y):  # noqa: ANN001
            from sgm_odometry.types import Matches

            return Matches(np.zeros((0, 2), np.int64), np.zeros(0), np.arange(len(enc_x)), np.arange(len(enc_y)))

    ds = KittiDataset(sim_root, "00")
    cfg = config_from_dict({"loop_closure": {"min_frame_gap": 1, "keyframe_distance_m": 0.5, "correspondences": "matcher"}})
    m = CountingMatcher()
    closer = make_loop_closer(cfg, m)
    pipe = SlamPipeline(cfg, matcher=m, loop_closer=closer)
    decisions = []
    for f in range(6):
        decisions += pipe.process(ds.scan(f)).loops
    kfs = list(closer.database)
    assert len(kfs) >= 3
    queries, candidates = {d.query_frame for d in decisions}, {d.match_frame for d in decisions}
    assert len(queries) >= 2
    # one encoding per scan by the front end, plus one per distinct candidate keyframe; queries are not re-encoded
    assert m.encoded == 6 + len(candidates)
    scan = ds.scan(kfs[-1].frame_index)
    own = downsample_scan(scan.points, 0.5, cfg.loop_closure.scan_max_range_m)
    # KISS-ICP voxelises before its range crop: at most a few points at the 60 m border differ
    assert abs(len(kfs[-1].scan_xyz_m) - len(own)) <= 0.01 * len(own)
    assert np.linalg.norm(kfs[-1].scan_xyz_m, axis=1).max() <= cfg.loop_closure.scan_max_range_m


def test_an_ambiguous_instance_estimate_does_not_override_an_intact_motion_model(sim_root: Path) -> None:
    """An instance estimate 1.5 m off the prediction with many inliers seeds ICP, ICP comes back to the
    prediction: the pose is KISS-ICP's own (ICP from the prediction), not the slightly different optimum
    reached from the wrong seed."""
    from dataclasses import replace

    from sgm_odometry.pipeline import Frontend, SlamPipeline

    ds = KittiDataset(sim_root, "00")
    cfg = config_from_dict({"frontend": {"use_matcher": False}})
    plain, tested = SlamPipeline(cfg), SlamPipeline(cfg)
    front = Frontend(cfg)
    for f in range(6):
        scan = ds.scan(f)
        a = plain.process(scan)
        fr = front(scan)
        if f == 4:  # the true motion 3 -> 4, shifted 1.5 m sideways: wrong, but "supported" by 20 inliers
            T = np.linalg.inv(a.T_world_prev) @ a.T_world_lidar
            T[:3, 3] += (0.0, 1.5, 0.0)
            fr = replace(fr, T_prev_curr=T, reason="", n_matches=20, n_inliers=20)
        b = tested.process(scan, fr)
        if f == 4:
            assert "returned to the prediction" in b.reason, b.reason
        np.testing.assert_allclose(b.T_world_lidar, a.T_world_lidar, atol=1e-9)
