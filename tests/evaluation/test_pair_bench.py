"""Pair benchmark: library (keys, RR/RTE against known transforms, no-overlap verdict, yaw bookkeeping, GT
refinement), pair lists, and the CLI's one-line errors. Small simulated frames (3x3 tiles) and a tiny
synthetic KITTI-layout sequence on disk."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from sgm_odometry.cli.app import main
from sgm_odometry.config import Config, SimulationConfig
from sgm_odometry.errors import DataError
from sgm_odometry.evaluation.pair_bench import (
    BenchOptions,
    DescriptorCorrespondences,
    bench_pair,
    check_pairs_present,
    parse_pairs,
    prepare_frame,
    run_pair_bench,
    summarize_method,
    yaw_matrix,
)
from sgm_odometry.geometry.se3 import se3_inverse

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tools"))
import make_pair_lists  # noqa: E402

CFG = Config()
FAST = SimulationConfig(neighbourhood_tiles=1)


@pytest.fixture(scope="module")
def world_a():
    from sgm_odometry.datasets.synthetic import SyntheticDataset

    return SyntheticDataset(route="test", frames=3, seed=1, config=FAST)


@pytest.fixture(scope="module")
def frames_a(world_a):
    return {f: prepare_frame(world_a.scan(f), CFG) for f in (0, 1)}


def _gt(ds, i, j):
    P = ds.gt_poses_lidar()
    return se3_inverse(P[i]) @ P[j]


def _offset(t_m=(0.0, 0.0, 0.0), yaw_deg=0.0):
    D = yaw_matrix(yaw_deg)
    D[:3, 3] = t_m
    return D


# ------------------------------------------------------------------------------------------- parsing


def test_parse_pairs_comments_and_blank_lines():
    p = parse_pairs("# header\n0 1\n\n 5\t12  # trailing\n3,4\n", "f.txt")
    assert p.tolist() == [[0, 1], [5, 12], [3, 4]]


@pytest.mark.parametrize(
    ("text", "needle"),
    [("0 1\n2 3 4\n", "f.txt:2: expected 2 columns"), ("0 1\n7\n", "f.txt:2: expected 2 columns"),
     ("0 x\n", "f.txt:1: frame indices must be integers"), ("0 -1\n", "f.txt:1: frame indices must be >= 0"),
     ("# nothing\n", "f.txt: no pairs")],
)
def test_parse_pairs_errors_name_the_line(text, needle):
    with pytest.raises(DataError) as e:
        parse_pairs(text, "f.txt")
    assert needle in str(e.value)
    assert "\n" not in str(e.value)


def test_check_pairs_present():
    check_pairs_present(np.array([[0, 1]]), [0, 1, 2], 3)
    with pytest.raises(DataError, match=r"pair 2 \(1 9\): frame 000009 is not present"):
        check_pairs_present(np.array([[0, 1], [1, 9]]), [0, 1, 2], 10, "p.txt")
    with pytest.raises(DataError, match="no GT pose for frame 2"):
        check_pairs_present(np.array([[0, 2]]), [0, 1, 2], 2)


# ------------------------------------------------------------------------------------------- metrics


def test_summary_rr_and_means_over_successful_pairs():
    recs = [
        {"rte_cm": 10.0, "rre_deg": 0.2, "rre_geodesic_deg": 0.1, "success": True, "accepted": True, "ms": 5.0},
        {"rte_cm": 30.0, "rre_deg": 0.4, "rre_geodesic_deg": 0.3, "success": True, "accepted": False, "ms": 7.0},
        {"rte_cm": 500.0, "rre_deg": 9.0, "rre_geodesic_deg": 8.0, "success": False, "accepted": True, "ms": 9.0},
        {"rte_cm": None, "rre_deg": None, "rre_geodesic_deg": None, "success": False, "accepted": False, "ms": 1.0},
    ]
    s = summarize_method(recs)
    assert s["rr_pct"] == pytest.approx(50.0)
    assert s["rte_cm_mean"] == pytest.approx(20.0)
    assert s["rre_deg_mean"] == pytest.approx(0.3)
    assert s["rte_cm_mean_all"] == pytest.approx(180.0)
    assert s["accepted_but_failed"] == 1 and s["succeeded_but_rejected"] == 1
    assert s["ms_per_pair_median"] == pytest.approx(6.0)


def test_bench_keys_and_rr_on_simulated_pairs(world_a):
    out = run_pair_bench(world_a.scan, world_a.gt_poses_lidar(), np.array([[0, 1], [0, 2]]),
                         DescriptorCorrespondences(CFG), CFG)
    for k in ("rr_pct", "rte_cm_mean", "rre_deg_mean", "rre_geodesic_deg_mean", "ip_pct", "ir_pct",
              "ms_per_pair_median", "pairs", "coarse", "baselines"):
        assert k in out, k
    assert set(out["baselines"]) == {"icp", "kiss_icp"}
    row = out["pairs"][0]
    for k in ("i", "j", "T_i_j", "rte_cm", "rre_deg", "success", "accepted", "n_matches", "method"):
        assert k in row, k
    assert (row["i"], row["j"]) == (0, 1)
    assert out["rr_pct"] == pytest.approx(100.0)
    # RTE recomputed from the reported T_i_j against GT
    T = np.asarray(row["T_i_j"])
    gt = _gt(world_a, 0, 1)
    assert row["rte_cm"] == pytest.approx(100 * np.linalg.norm(T[:3, 3] - gt[:3, 3]), rel=1e-9)
    assert row["rte_cm"] < 5.0 and row["accepted"]
    assert len(out["coarse"]["pairs"]) == 2 and len(out["baselines"]["icp"]["pairs"]) == 2
    assert 0.0 < out["ip_pct"] <= 100.0 and 0.0 < out["ir_pct"] <= 100.0


@pytest.mark.parametrize(("t_m", "yaw_deg", "success"), [((1.0, 0.0, 0.0), 2.0, True), ((2.5, 0.0, 0.0), 0.0, False),
                                                         ((0.0, 0.0, 0.0), 6.0, False)])
def test_success_follows_the_rr_thresholds_against_the_given_gt(frames_a, world_a, t_m, yaw_deg, success):
    """A GT that is off by a known transform D: the errors equal D's, and RR follows 2 m / 5 deg."""
    D = _offset(t_m, yaw_deg)
    T_true = _gt(world_a, 0, 1)
    out = bench_pair(0, 1, frames_a[0], frames_a[1], T_true @ D, DescriptorCorrespondences(CFG), CFG,
                     BenchOptions(baselines=False, refine_gt="never"))
    m = out["main"]
    assert m["success"] is success
    assert m["rte_cm"] == pytest.approx(100 * np.linalg.norm(T_true[:3, :3] @ np.asarray(t_m)), abs=5.0)
    assert m["rre_deg"] == pytest.approx(yaw_deg, abs=0.3)
    assert m["accepted"]  # the verdict does not look at GT


def test_no_overlap_pair_is_not_accepted(frames_a):
    """Frames of two different simulated worlds: no method may accept the pair."""
    from sgm_odometry.datasets.synthetic import SyntheticDataset

    other = prepare_frame(SyntheticDataset(route="test", frames=1, seed=2, config=FAST).scan(0), CFG)
    out = bench_pair(0, 0, frames_a[0], other, np.eye(4), DescriptorCorrespondences(CFG), CFG)
    for k in ("main", "coarse", "icp", "kiss_icp"):
        assert out[k]["accepted"] is False, (k, out[k])


def test_reverse_revisit_turned_source(world_a, frames_a):
    """Source turned by 180 deg: the instance method still registers (T_i_j in the original frames), plain ICP does not."""
    turned = prepare_frame(world_a.scan(1), CFG, yaw_deg=180.0)
    gt = _gt(world_a, 0, 1)
    out = bench_pair(0, 1, frames_a[0], turned, gt, DescriptorCorrespondences(CFG), CFG)
    assert out["main"]["success"] and out["main"]["rte_cm"] < 5.0
    assert np.allclose(np.asarray(out["main"]["T_i_j"])[:3, :3], gt[:3, :3], atol=0.01)
    assert not out["icp"]["success"]


def test_gt_refinement_recovers_a_height_offset(world_a, frames_a):
    """GT 0.25 m off in height (like KITTI loop pair 00 52/4501): refined by ICP from GT, the judge is right again."""
    T_true = _gt(world_a, 0, 1)
    bad = T_true @ _offset((0.0, 0.0, 0.25))
    corr = DescriptorCorrespondences(CFG)
    raw = bench_pair(0, 1, frames_a[0], frames_a[1], bad, corr, CFG, BenchOptions(refine_gt="never", baselines=False))
    ref = bench_pair(0, 1, frames_a[0], frames_a[1], bad, corr, CFG, BenchOptions(refine_gt="always", baselines=False))
    assert raw["main"]["rte_cm"] > 20.0
    assert ref["gt_refined"] and ref["gt_refine_delta_cm"] == pytest.approx(25.0, abs=3.0)
    assert ref["main"]["rte_cm"] < 3.0
    assert ref["main"]["rte_cm_raw_gt"] == pytest.approx(raw["main"]["rte_cm"], abs=1e-6)
    # auto: a 1-frame gap is below the default gap, so no refinement
    auto = bench_pair(0, 1, frames_a[0], frames_a[1], bad, corr, CFG, BenchOptions(baselines=False))
    assert not auto["gt_refined"]


# ------------------------------------------------------------------------------------------- pair lists


def test_distance_pairs_fcgf_protocol():
    frames = np.arange(40)
    pos = np.zeros((40, 3))
    pos[:, 0] = frames * 1.0  # 1 m per frame
    p = make_pair_lists.distance_pairs(frames, pos, 10.0)
    assert p.tolist() == [[0, 10], [11, 21], [22, 32]]
    assert make_pair_lists.consecutive_pairs(np.array([0, 1, 2, 5, 6])).tolist() == [[0, 1], [1, 2], [5, 6]]
    assert len(make_pair_lists.spread(np.arange(20).reshape(10, 2), 3)) == 3


# ------------------------------------------------------------------------------------------- CLI

CALIB = "P0: " + " ".join(["0"] * 12) + "\nTr: 1 0 0 0 0 1 0 0 0 0 1 0\n"


@pytest.fixture(scope="module")
def seq_root(tmp_path_factory, world_a):
    """A 3-frame KITTI-layout sequence on disk (frames of world_a; identity Tr, so LiDAR = camera poses)."""
    from sgm_odometry.io.pointcloud import write_bin, write_label

    root = tmp_path_factory.mktemp("kitti")
    seq = root / "sequences" / "00"
    (seq / "velodyne").mkdir(parents=True)
    (seq / "labels").mkdir()
    (seq / "calib.txt").write_text(CALIB)
    for f in range(3):
        s = world_a.scan(f)
        write_bin(seq / "velodyne" / f"{f:06d}.bin", s.points)
        write_label(seq / "labels" / f"{f:06d}.label", s.semantic_raw, s.instance_id)
    (root / "poses").mkdir()
    P = world_a.gt_poses_lidar()
    (root / "poses" / "00.txt").write_text("\n".join(" ".join(f"{v:.9f}" for v in T[:3].ravel()) for T in P) + "\n")
    return root


def _run(root, pairs_text, tmp_path, *extra):
    pf = tmp_path / "pairs.txt"
    pf.write_text(pairs_text)
    return main(["bench", "pairs", "--data", str(root), "--sequence", "00", "--pairs", str(pf), *extra])


def test_cli_bad_pairs_file_one_line_errors(seq_root, tmp_path, capsys):
    assert _run(seq_root, "0 1\n1 2 3\n", tmp_path) == 2
    err = capsys.readouterr().err.strip()
    assert "pairs.txt:2: expected 2 columns" in err and "\n" not in err
    assert _run(seq_root, "0 1\n1 7\n", tmp_path) == 2
    err = capsys.readouterr().err.strip()
    assert "frame 000007 is not present" in err and "\n" not in err
    assert main(["bench", "pairs", "--data", str(seq_root), "--sequence", "00", "--pairs", str(tmp_path / "none.txt")]) == 2
    err = capsys.readouterr().err.strip()
    assert "cannot read the pairs file" in err and "\n" not in err


def test_cli_deepsgm_without_weights_is_a_clear_error(seq_root, tmp_path, capsys):
    assert _run(seq_root, "0 1\n", tmp_path, "--weights", str(tmp_path / "missing.pt")) == 2
    assert "weights file not found" in capsys.readouterr().err


def test_cli_json_and_table(seq_root, tmp_path, capsys):
    out_json = tmp_path / "b.json"
    assert _run(seq_root, "0 1\n", tmp_path, "--matcher", "descriptor", "--no-baselines", "--json", str(out_json)) == 0
    text = capsys.readouterr().out
    assert "descriptor+ransac+icp" in text and "NOT the DeepSGM matcher" in text
    d = json.loads(out_json.read_text())
    assert d["matcher"] == "descriptor" and d["rr_pct"] == pytest.approx(100.0)
    assert d["pairs"][0]["success"] and d["baselines"] == {}


def test_cli_frame_without_labels_is_a_clear_error(seq_root, tmp_path, capsys):
    lab = seq_root / "sequences" / "00" / "labels" / "000002.label"
    keep = lab.read_bytes()
    lab.unlink()
    try:
        assert _run(seq_root, "0 1\n1 2\n", tmp_path) == 2
    finally:
        lab.write_bytes(keep)
    err = capsys.readouterr().err.strip()
    assert "no label file for frame 000002" in err and "\n" not in err


def test_union_source_keeps_matcher_and_descriptor_pairs(frames_a):
    """``both``: the union of a matcher's matches (a stand-in here) and the descriptor proposals."""
    from types import SimpleNamespace

    from sgm_odometry.evaluation.pair_bench import MatcherCorrespondences, UnionCorrespondences
    from sgm_odometry.types import Matches

    src, tgt = frames_a[1], frames_a[0]
    fake = Matches(np.array([[0, 0], [1, 2]]), np.array([0.9, 0.8]), np.zeros(0, np.int64), np.zeros(0, np.int64))

    class FakeMatcher:
        def match_detailed(self, ix, gx, iy, gy):
            assert (ix, iy) == (src.instances, tgt.instances)  # X = source (frame j), Y = target (frame i)
            return SimpleNamespace(matches=fake, status="ok", candidates=lambda top_k, min_prob: fake)

    desc = DescriptorCorrespondences(CFG)(src, tgt)
    both = UnionCorrespondences(FakeMatcher(), CFG)(src, tgt)
    got = {tuple(p) for p in both.pairs.tolist()}
    assert got == {tuple(p) for p in desc.pairs.tolist()} | {(0, 0), (1, 2)}
    assert MatcherCorrespondences(FakeMatcher())(src, tgt) is fake
    u = UnionCorrespondences(FakeMatcher(), CFG)
    u(src, tgt)
    assert u.last_hard is fake  # IP / IR are measured on the matcher's own matches


def test_ransac_gets_the_candidates_ip_uses_the_hard_matches(frames_a, world_a):
    """A source whose candidates differ from its hard matches: RANSAC registers from the candidates (the
    descriptor proposals here), n_matches / IP count the hard matches (one wrong pair)."""
    from sgm_odometry.types import Matches

    desc = DescriptorCorrespondences(CFG)
    wrong = Matches(np.array([[0, 1]]), np.array([0.9]), np.zeros(0, np.int64), np.zeros(0, np.int64))

    class Split:
        name = "split"

        def __init__(self) -> None:
            self.last_hard = None

        def __call__(self, source, target):
            self.last_hard = wrong
            return desc(source, target)

    out = bench_pair(0, 1, frames_a[0], frames_a[1], _gt(world_a, 0, 1), Split(), CFG,
                     BenchOptions(baselines=False, refine_gt="never"))
    assert out["main"]["success"] and out["main"]["n_matches"] == 1
    assert out["main"]["n_candidates"] == len(desc(frames_a[1], frames_a[0])) > 1
    assert out["matching"]["n_correct_matches"] <= 1  # IP over the one hard pair, not over the candidates
    assert out["matching"]["ip"] in (0.0, 1.0)
