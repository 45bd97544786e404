"""``sgm-odometry bench sim-realism``: simulated vs real SemanticKITTI scans, side by side (issue 3).

Real frames: the labelled scans in ``../shared/data/real`` (seq 07 frames 0-3, seq 00 frames 0, 1, 2, 52,
4501). Simulated: ``--frames`` scans spread evenly over a route (default: the demo route), plus a speed run
over consecutive frames (ray casting + labels, no disk, tile generation included).

Figures: points per scan, ring count (rings found from the azimuth wrap, the way the scans are stored),
per-class and grouped point fractions vs the ``content`` table of semantic-kitti.yaml, range median /
share beyond 50 m / maximum, instances per class per scan (sgm_odometry.semantics.extract_instances with
the default semantics config), generation speed, and per class of SURFACE_CLASSES the surface roughness
(median over points 3-20 m away of the local plane residual: square root of the smallest eigenvalue of the
covariance of the 12 nearest points [cm]), the range relief along and across the rings (median |second
difference of the range| of neighbouring pixels in the 64 x 1024 range image, 3-20 m [cm]: a real HDL-64E is
smooth along a ring and steps between rings, its lasers' own offsets), the share of points with intensity 0 and
the intensity band (percentiles 10/50/90 of the non-zero intensities: a segmenter leans on them), and the ring
intensity step (median |log ratio| of a class's median intensity in adjacent rows of the range image: each real
laser has its own intensity calibration), and the correlation of the log intensity of neighbouring pixels of a
class along and across the rings (real intensities vary smoothly along a ring). These are
what a segmenter trained on the simulator can tell vegetation from walls and fences and cars from the rest by.

Motion: the route's constant-velocity predictability (``evaluation.motion``: median rotation error per frame
about roll / pitch / yaw and translation error of the prediction KISS-ICP makes) against KITTI's GT poses
00-10 (``mdgat_kitti/KITTI/poses`` under the real folder); a figure is ok inside KITTI's range over sequences.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from sgm_odometry.cli.common import add_config_option, add_json_option, load_config_arg, write_json

GROUPS: dict[str, tuple[int, ...]] = {
    "ground": (40, 44, 48, 49, 60, 72),
    "structure": (50, 51, 52),
    "vegetation+trunk": (70, 71),
    "vehicles": (10, 11, 13, 15, 16, 18, 20, 252, 256, 257, 258, 259),
    "poles+signs": (80, 81),
}
# targets of issue 3: relative tolerance on the grouped content (poles+signs: factor 3)
TOLERANCE = {"ground": ("rel", 0.5), "structure": ("rel", 0.5), "vegetation+trunk": ("rel", 0.5), "vehicles": ("rel", 0.5),
             "poles+signs": ("factor", 3.0)}

#: train classes whose surface roughness and zero-intensity share are reported
SURFACE_CLASSES = ("car", "road", "sidewalk", "building", "fence", "vegetation", "trunk", "terrain", "pole")

REAL_FRAMES = [
    ("07", 0, "segnet4d/demo_data/velodyne/000000.bin", "segnet4d/demo_data/labels/000000.label"),
    ("07", 1, "segnet4d/demo_data/velodyne/000001.bin", "segnet4d/demo_data/labels/000001.label"),
    ("07", 2, "segnet4d/demo_data/velodyne/000002.bin", "segnet4d/demo_data/labels/000002.label"),
    ("07", 3, "segnet4d/demo_data/velodyne/000003.bin", "segnet4d/demo_data/labels/000003.label"),
    ("00", 0, "patchworkpp/data/000000.bin", "semkitti_visualizer/src/example/label/000000.label"),
    ("00", 1, "patchworkpp/data/000001.bin", "semkitti_visualizer/src/example/label/000001.label"),
    ("00", 2, "patchworkpp/data/000002.bin", "semkitti_visualizer/src/example/label/000002.label"),
    ("00", 52, "sglc/demo_data/positive/000052.bin", "sglc/demo_data/positive/000052.label"),
    ("00", 4501, "sglc/demo_data/positive/004501.bin", "sglc/demo_data/positive/004501.label"),
]


KITTI_POSES = "mdgat_kitti/KITTI/poses"
MOTION_FIGURES = ("cv_roll_deg", "cv_pitch_deg", "cv_yaw_deg", "cv_translation_m")


def _motion(route: Any, real_dir: Path) -> dict[str, Any]:
    """The route's motion statistics and KITTI GT's per sequence (those found under ``real_dir``)."""
    from sgm_odometry.evaluation.motion import motion_statistics
    from sgm_odometry.io.poses import read_kitti_poses
    from sgm_odometry.simulation.routes import kitti00_calib

    calib = kitti00_calib()  # Tr differs between KITTI's drives by < 1 deg: the medians do not notice
    kitti = {}
    for f in sorted((real_dir / KITTI_POSES).glob("*.txt")):
        T = calib.lidar_poses_from_camera(read_kitti_poses(f).poses)
        kitti[f.stem] = motion_statistics(T).as_dict()
    sim = motion_statistics(route.T_world_lidar).as_dict()
    ok = {k: (bool(min(v[k] for v in kitti.values()) <= sim[k] <= max(v[k] for v in kitti.values())) if kitti else None)
          for k in MOTION_FIGURES}
    return {"sim": sim, "kitti": kitti, "ok": ok}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=int, default=40, metavar="N", help="simulated scans spread over the route (default 40)")
    p.add_argument("--route", default="demo", metavar="NAME", help="built-in route (default demo)")
    p.add_argument("--poses", type=Path, default=None, metavar="FILE", help="follow a KITTI pose file instead of --route")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--speed-frames", type=int, default=100, metavar="N", help="consecutive frames timed for scans/s")
    p.add_argument("--real", type=Path, default=None, metavar="DIR",
                   help="real data folder (default: <repo>/../shared/data/real)")
    add_config_option(p)
    add_json_option(p)


def _rings(points: Any) -> int:
    import numpy as np

    az = np.arctan2(points[:, 1], points[:, 0])
    starts = (az[:-1] < 0) & (az[1:] >= 0) & (np.diff(az) < np.pi / 2)
    return int(np.count_nonzero(starts) + 1)


#: per-class surface figures: roughness, range relief, zero-intensity share, percentiles of the non-zero intensities,
#: the intensity step between adjacent rings, the intensity correlation of neighbouring pixels along / across rings,
#: the share seen through gaps of something nearer (``_seen_through``)
_SURFACE_KEYS = ("roughness_cm", "relief_along_cm", "relief_across_cm", "seen_through", "zero_intensity", "zero_after_zero",
                 "zero_across_zero",
                 "intensity_q10", "intensity_q50", "intensity_q90", "ring_intensity_step", "intensity_corr_along",
                 "intensity_corr_across")


def _surface(points: Any, train: Any, names: dict[int, str]) -> dict[str, dict[str, float]]:
    """Per class of SURFACE_CLASSES: roughness median [cm] (points 3-20 m away, every 5th), intensity-0 share,
    percentiles 10/50/90 of the non-zero intensities, the ring intensity step (``_ring_intensity_step``) and the
    intensity correlation along / across the rings (``_intensity_correlation``)."""
    import numpy as np
    from scipy.spatial import cKDTree

    xyz = points[:, :3].astype(np.float64)
    r = np.linalg.norm(xyz, axis=1)
    sel = np.flatnonzero((r > 3.0) & (r < 20.0))[::5]
    rough = np.full(len(points), np.nan)
    if sel.size:
        _, nn = cKDTree(xyz).query(xyz[sel], k=12)
        nb = xyz[nn] - xyz[nn].mean(axis=1, keepdims=True)
        ev = np.linalg.eigvalsh(np.einsum("nki,nkj->nij", nb, nb) / 12.0)
        rough[sel] = np.sqrt(np.maximum(ev[:, 0], 0.0)) * 100.0
    along, across, pix_train, pix_intensity = _relief(points, train)
    near_pix, through = _seen_through(points, pix_train)
    ids = {v: k for k, v in names.items()}
    out: dict[str, dict[str, float]] = {}
    for name in SURFACE_CLASSES:
        m = train == ids[name]
        if np.count_nonzero(m) < 50:
            continue
        rv = rough[m]
        rv = rv[np.isfinite(rv)]
        pix = pix_train == ids[name]
        pa, pc = along[pix], across[pix]
        pa, pc = pa[np.isfinite(pa)], pc[np.isfinite(pc)]
        out[name] = {"roughness_cm": float(np.median(rv)) if rv.size >= 20 else float("nan"),
                     "relief_along_cm": float(np.median(pa)) if pa.size >= 20 else float("nan"),
                     "relief_across_cm": float(np.median(pc)) if pc.size >= 20 else float("nan"),
                     "seen_through": float(np.mean(through[pix & near_pix])) if np.count_nonzero(pix & near_pix) >= 20
                     else float("nan"),
                     "zero_intensity": float(np.mean(points[m, 3] == 0.0))}
        lit = points[m, 3][points[m, 3] > 0]  # the intensity band of the non-zero returns (the network's cue)
        for q in (10, 50, 90):
            out[name][f"intensity_q{q}"] = float(np.percentile(lit, q)) if lit.size >= 20 else float("nan")
        out[name]["ring_intensity_step"] = _ring_intensity_step(pix_intensity, pix)
        out[name]["zero_after_zero"] = _zero_after_zero(pix_intensity, pix)
        out[name]["zero_across_zero"] = _zero_after_zero(pix_intensity, pix, axis=-2)
        for key, axis in (("intensity_corr_along", -1), ("intensity_corr_across", -2)):
            out[name][key] = _intensity_correlation(pix_intensity, pix, axis)
    return out


def _intensity_correlation(intensity: Any, mask: Any, axis: int, min_pairs: int = 200) -> float:
    """Correlation of the log intensity of neighbouring pixels of one class (both lit) along ``axis`` of the range
    image (-1: along a ring, -2: across rings); intensity, mask (H, W); NaN below ``min_pairs`` pairs.

    Real HDL-64E intensities vary smoothly along a ring inside one surface (facades and roads about 0.7); a
    simulator whose variation is per return reads near 0.
    """
    import numpy as np

    lit = mask & (intensity > 0)
    log_i = np.where(lit, np.log(np.maximum(intensity, 1e-6)), 0.0)
    a, b = (log_i[:, :-1], log_i[:, 1:]) if axis == -1 else (log_i[:-1], log_i[1:])
    la, lb = (lit[:, :-1], lit[:, 1:]) if axis == -1 else (lit[:-1], lit[1:])
    ok = la & lb
    if ok.sum() < min_pairs:
        return float("nan")
    return float(np.corrcoef(a[ok], b[ok])[0, 1])


def _zero_after_zero(intensity: Any, mask: Any, axis: int = -1, min_pairs: int = 50) -> float:
    """P(a pixel of one class reads intensity 0 | its neighbour of the same class reads 0), the neighbour to its
    left along the ring (``axis`` -1) or in the row above (-2); intensity, mask (H, W); NaN below ``min_pairs``
    such neighbours.

    Against the class's zero share it tells clustered dark returns from independent ones: real car paint reads 0
    in patches (0.87 next to a 0 along the ring against 0.53 overall), a per-return coin reads its own share. Real
    dark returns cluster more along a ring than across (building 0.71 / 0.43 at 0.05): part belongs to the laser.
    """
    import numpy as np

    zero = mask & (intensity == 0)
    if axis == -1:
        both, z0, z1 = mask[:, :-1] & mask[:, 1:], zero[:, :-1], zero[:, 1:]
    else:
        both, z0, z1 = mask[:-1] & mask[1:], zero[:-1], zero[1:]
    first_zero = z0 & both
    if first_zero.sum() < min_pairs:
        return float("nan")
    return float((first_zero & z1).sum() / first_zero.sum())


def _ring_intensity_step(intensity: Any, mask: Any, min_pixels: int = 30) -> float:
    """Median |log ratio| of the median non-zero intensity of one class in adjacent rows of the range image.

    intensity, mask: (H, W); rows with fewer than ``min_pixels`` lit pixels of the class are skipped. Each laser
    of a real HDL-64E has its own intensity calibration, which shows here as a step between rings (NaN: too few rows).
    """
    import numpy as np

    lit = mask & (intensity > 0)
    med = np.array([np.median(intensity[i][lit[i]]) if lit[i].sum() >= min_pixels else np.nan for i in range(lit.shape[0])])
    step = np.abs(np.diff(np.log(med)))
    step = step[np.isfinite(step)]
    return float(np.median(step)) if step.size >= 3 else float("nan")


def _relief(points: Any, train: Any) -> tuple[Any, Any, Any]:
    """Range relief in the 64 x 1024 range image, pixels 3-20 m away: |second difference of the range| [cm]
    along a row (a laser ring: sensor noise and surface texture) and across rows (plus each laser's own offset),
    NaN where a neighbour is empty or out of range, the pixel's train class and its intensity. Each (64, 1024)."""
    import numpy as np

    from sgm_odometry.segmentation.projection import ProjectionParams, project, project_labels, range_second_difference

    ri = project(np.asarray(points, dtype=np.float32), ProjectionParams(width=1024))
    r = ri.image[0]
    near = ri.mask & (r > 3.0) & (r < 20.0)
    relief = []
    for axis in (-1, -2):
        d2, ok = range_second_difference(r, near, axis)
        relief.append(np.where(ok, np.abs(d2.astype(np.float64)) * 100.0, np.nan))
    return relief[0], relief[1], project_labels(train, ri, fill=-1), ri.image[4]


def _seen_through(points: Any, pix_train: Any, gap_m: float = 1.0) -> tuple[Any, Any]:
    """(64, 1024) bools: the pixel is 3-20 m away, and: it has a neighbour one or two columns away along its ring that is of
    another class and more than ``gap_m`` nearer: it is seen through a gap (a railing's slats, a hedge's holes, a car's
    windows). On KITTI 07 a quarter of the lawn pixels are seen through a garden railing."""
    import numpy as np

    from sgm_odometry.segmentation.projection import ProjectionParams, project

    ri = project(np.asarray(points, dtype=np.float32), ProjectionParams(width=1024))
    r = np.where(ri.mask, ri.image[0], np.nan)
    out = np.zeros(r.shape, dtype=bool)
    for dc in (-2, -1, 1, 2):
        r2 = np.roll(r, dc, axis=1)
        l2 = np.roll(pix_train, dc, axis=1)
        with np.errstate(invalid="ignore"):
            out |= (r2 < r - gap_m) & (l2 != pix_train) & (l2 >= 0)
    with np.errstate(invalid="ignore"):
        near = (r > 3.0) & (r < 20.0)
    return near, out & near


#: the road plane under the sensor (``_road_plane``): KITTI's HDL-64E sees it tilted, pitch +0.2..+0.95 deg and roll
#: -0.4..-1.7 deg on the 9 labelled frames, 1.76-1.80 m below it
_PLANE_KEYS = ("road_pitch_deg", "road_roll_deg", "road_height_m", "road_plane_residual_cm")


def _road_plane(points: Any, train: Any, road_id: int = 9, min_points: int = 500) -> dict[str, float]:
    """Least-squares plane z = a x + b y + c through the road points 3-25 m from the sensor: pitch atan(a) and
    roll atan(b) [deg] (the ground rising forward / to the left in the LiDAR frame), the height c [m] at the sensor
    and the plane's residual sd [cm]; NaN with fewer than ``min_points`` road points."""
    import numpy as np

    r = np.linalg.norm(points[:, :2], axis=1)
    m = (train == road_id) & (r > 3.0) & (r < 25.0)
    if np.count_nonzero(m) < min_points:
        return {k: float("nan") for k in _PLANE_KEYS}
    p = points[m, :3].astype(np.float64)
    a = np.c_[p[:, 0], p[:, 1], np.ones(len(p))]
    coef = np.linalg.lstsq(a, p[:, 2], rcond=None)[0]
    return {"road_pitch_deg": float(np.degrees(np.arctan(coef[0]))), "road_roll_deg": float(np.degrees(np.arctan(coef[1]))),
            "road_height_m": float(coef[2]), "road_plane_residual_cm": float(np.std(p[:, 2] - a @ coef) * 100.0)}


def _stats(scan: Any, sem_cfg: Any, extract: Any) -> dict[str, Any]:
    import numpy as np

    from sgm_odometry.labelmap import semantic_kitti

    lm = semantic_kitti()
    pts = scan.points
    r = np.linalg.norm(pts[:, :3], axis=1)
    raw = scan.semantic_raw.astype(np.int64)
    n = max(len(raw), 1)
    train = lm.to_train(raw)
    per_class = {lm.train_names[int(t)]: float(c) / n for t, c in zip(*np.unique(train, return_counts=True))}
    groups = {g: float(np.isin(raw, ids).sum()) / n for g, ids in GROUPS.items()}
    out: dict[str, Any] = {
        "points": int(len(pts)), "rings": _rings(pts), "range_median_m": float(np.median(r)),
        "pct_beyond_50m": 100.0 * float(np.mean(r > 50.0)), "range_max_m": float(r.max()),
        "intensity_mean": float(pts[:, 3].mean()), "class_fractions": per_class, "group_fractions": groups,
        "surface": _surface(pts, train, lm.train_names),
    } | _road_plane(pts, train)
    if extract is not None:
        inst = extract(scan, sem_cfg)
        counts = np.bincount(inst.class_ids, minlength=len(inst.class_names)) if len(inst) else np.zeros(len(inst.class_names), int)
        out["instances"] = {name: int(c) for name, c in zip(inst.class_names, counts)}
        out["instances_total"] = int(len(inst))
    return out


def _summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    import numpy as np

    def agg(vals: list[float]) -> dict[str, float]:
        a = np.asarray(vals, dtype=float)
        a = a[np.isfinite(a)]
        if a.size == 0:
            return {"mean": float("nan"), "min": float("nan"), "max": float("nan")}
        return {"mean": float(a.mean()), "min": float(a.min()), "max": float(a.max())}

    s: dict[str, Any] = {k: agg([r[k] for r in rows]) for k in ("points", "rings", "range_median_m", "pct_beyond_50m",
                                                              "range_max_m", "intensity_mean", *_PLANE_KEYS)}
    s["group_fractions"] = {g: agg([r["group_fractions"][g] for r in rows]) for g in GROUPS}
    names = sorted({k for r in rows for k in r["class_fractions"]})
    s["class_fractions"] = {k: agg([r["class_fractions"].get(k, 0.0) for r in rows]) for k in names}
    surf: dict[str, Any] = {}
    for name in SURFACE_CLASSES:
        for key in _SURFACE_KEYS:
            vals = [r["surface"][name][key] for r in rows if name in r["surface"] and np.isfinite(r["surface"][name][key])]
            if vals:
                surf.setdefault(name, {})[key] = agg(vals)
    s["surface"] = surf
    if "instances" in rows[0]:
        cls = list(rows[0]["instances"])
        s["instances"] = {k: agg([r["instances"][k] for r in rows]) for k in cls}
        s["instances_total"] = agg([r["instances_total"] for r in rows])
    return s


def run(args: argparse.Namespace) -> int:
    import time

    import numpy as np

    from sgm_odometry.errors import SimulationError
    from sgm_odometry.io.pointcloud import decode_labels, read_bin, read_label
    from sgm_odometry.labelmap import semantic_kitti
    from sgm_odometry.simulation import LidarSimulator, SimSettings, make_route
    from sgm_odometry.types import Scan

    cfg = load_config_arg(args)
    if args.frames <= 0 or args.speed_frames <= 0:
        raise SimulationError("--frames and --speed-frames must be positive")
    try:
        from sgm_odometry.semantics import extract_instances
    except ImportError:  # the instances issue has not landed: leave the column out
        extract_instances = None
    real_dir = args.real or (Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real")
    real_rows = []
    for seq, frame, b, lab in REAL_FRAMES:
        if not (real_dir / b).is_file():
            continue
        sem, inst = decode_labels(read_label(real_dir / lab))
        scan = Scan(frame_index=frame, points=read_bin(real_dir / b), semantic_raw=sem, instance_id=inst)
        real_rows.append(_stats(scan, cfg.semantics, extract_instances))
    route = make_route(None if args.poses else args.route, args.poses, seed=args.seed)
    settings = SimSettings.from_config(getattr(cfg, "simulation", None))
    sim = LidarSimulator(route, seed=args.seed, settings=settings)
    n = min(args.frames, len(route))
    picks = np.unique(np.linspace(0, len(route) - 1, n).round().astype(int))
    sim_rows = []
    for i in picks:
        f = sim.simulate(int(i))
        scan = Scan(frame_index=int(i), points=f.points, semantic_raw=f.semantic_raw, instance_id=f.instance_id)
        sim_rows.append(_stats(scan, cfg.semantics, extract_instances))
    # speed: a fresh simulator over consecutive frames (tile generation and scene builds included)
    sim2 = LidarSimulator(route, seed=args.seed, settings=settings)
    start = min(len(route) // 3, max(len(route) - args.speed_frames - 1, 0))
    t0 = time.perf_counter()
    sim2.simulate(start)
    first_s = time.perf_counter() - t0
    k = min(args.speed_frames, len(route) - start - 1)
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(start + 1, start + 1 + k):
        sim2.simulate(i)
    per_scan = (time.perf_counter() - t0) / max(k, 1)
    cpu_per_scan = (time.process_time() - c0) / max(k, 1)

    lm = semantic_kitti()
    content = {g: float(sum(lm.content.get(i, 0.0) for i in ids)) for g, ids in GROUPS.items()}
    real = _summary(real_rows) if real_rows else None
    simu = _summary(sim_rows)
    verdict = {}
    for g, (kind, tol) in TOLERANCE.items():
        v, c = simu["group_fractions"][g]["mean"], content[g]
        verdict[g] = bool(abs(v - c) <= tol * c) if kind == "rel" else bool(c / tol <= v <= c * tol)
    pts = simu["points"]["mean"]
    verdict["points_115k_130k"] = bool(115_000 <= pts <= 130_000)
    verdict["rings_64"] = bool(simu["rings"]["min"] == 64 and simu["rings"]["max"] == 64)
    verdict["speed_10_scans_per_s"] = bool(1.0 / per_scan >= 10.0)

    def cell(s: dict[str, Any] | None, key: str, fmt: str, sub: str | None = None) -> str:
        if s is None:
            return "-"
        d = s.get(key) if sub is None else s.get(key, {}).get(sub)
        if d is None:
            return "-"
        return f"{d['mean']:{fmt}} [{d['min']:{fmt}}..{d['max']:{fmt}}]"

    print(f"sim-realism: real = {len(real_rows)} labelled SemanticKITTI scans ({real_dir}); "
          f"sim = {len(sim_rows)} scans over route {route.name!r} ({len(route)} frames), seed {args.seed}")
    print(f"{'figure':28s} {'real mean [min..max]':34s} {'sim mean [min..max]':34s} {'content':>8s}  ok")
    rows = [("points/scan", "points", ".0f", None), ("rings", "rings", ".0f", None),
            ("range median [m]", "range_median_m", ".1f", None), ("% points > 50 m", "pct_beyond_50m", ".2f", None),
            ("range max [m]", "range_max_m", ".1f", None), ("intensity mean", "intensity_mean", ".3f", None),
            ("road plane pitch [deg]", "road_pitch_deg", ".2f", None), ("road plane roll [deg]", "road_roll_deg", ".2f", None),
            ("road plane height [m]", "road_height_m", ".2f", None),
            ("road plane residual [cm]", "road_plane_residual_cm", ".1f", None)]
    for label, key, fmt, sub in rows:
        ok = {"points": verdict["points_115k_130k"], "rings": verdict["rings_64"]}.get(key)
        print(f"{label:28s} {cell(real, key, fmt):34s} {cell(simu, key, fmt):34s} {'':>8s}  {'' if ok is None else ('yes' if ok else 'NO')}")
    for g in GROUPS:
        print(f"{'group ' + g:28s} {cell(real, 'group_fractions', '.4f', g):34s} {cell(simu, 'group_fractions', '.4f', g):34s} "
              f"{content[g]:8.4f}  {'yes' if verdict[g] else 'NO'}")
    for name in sorted(set(simu["class_fractions"]) | set(real["class_fractions"] if real else [])):
        print(f"{'  ' + name:28s} {cell(real, 'class_fractions', '.4f', name):34s} {cell(simu, 'class_fractions', '.4f', name):34s}")
    print("surface per class (roughness: local plane residual [cm], points 3-20 m; relief along / across: median |second "
          "difference of the range| [cm] along a ring / across rings in the 64 x 1024 range image, 3-20 m; zero: share of "
          "intensity-0 points):")
    label = {"roughness_cm": " roughness", "relief_along_cm": " relief along", "relief_across_cm": " relief across",
             "seen_through": " seen through",
             "zero_intensity": " zero int.", "zero_after_zero": " zero after zero",
             "zero_across_zero": " zero below zero", "intensity_q10": " int. q10",
             "intensity_q50": " int. q50", "intensity_q90": " int. q90", "ring_intensity_step": " ring int. step",
             "intensity_corr_along": " int. corr along", "intensity_corr_across": " int. corr across"}
    for name in SURFACE_CLASSES:
        for key in _SURFACE_KEYS:
            print(f"{'  ' + name + label[key]:28s} "
                  f"{cell(real.get('surface', {}).get(name) if real else None, key, '.2f'):34s} "
                  f"{cell(simu['surface'].get(name), key, '.2f'):34s}")
    if "instances" in simu:
        print("instances per scan (semantics.extract_instances, default config):")
        for name in simu["instances"]:
            print(f"{'  ' + name:28s} {cell(real, 'instances', '.1f', name):34s} {cell(simu, 'instances', '.1f', name):34s}")
        print(f"{'  total':28s} {cell(real, 'instances_total', '.1f'):34s} {cell(simu, 'instances_total', '.1f'):34s}")
    else:
        print("instances per scan: left out (sgm_odometry.semantics.extract_instances is not available)")
    motion = _motion(route, real_dir)
    print(f"motion (constant-velocity prediction error per frame, median over moving frames; KITTI GT "
          f"{len(motion['kitti'])} sequences):")
    for key in MOTION_FIGURES:
        vals = [v[key] for v in motion["kitti"].values()]
        real_cell = f"{np.median(vals):.4f} [{min(vals):.4f}..{max(vals):.4f}]" if vals else "-"
        ok = motion["ok"][key]
        print(f"{'  ' + key:28s} {real_cell:34s} {motion['sim'][key]:<34.4f} {'':>8s}  "
              f"{'' if ok is None else ('yes' if ok else 'NO')}")
    print(f"generation: {1.0 / per_scan:.1f} scans/s over {k} consecutive frames (ray casting + labels, no disk, "
          f"tiles included; first frame {first_s:.2f} s incl. world set-up); target >= 10: "
          f"{'yes' if verdict['speed_10_scans_per_s'] else 'NO'}; CPU time {1000 * cpu_per_scan:.0f} ms/scan "
          f"(all threads; wall time depends on what else runs)")
    write_json(args.json, {"real": real, "sim": simu, "content": content, "verdict": verdict, "motion": motion,
                           "speed": {"scans_per_s": 1.0 / per_scan, "cpu_ms_per_scan": 1000 * cpu_per_scan, "frames": k,
                                     "first_frame_s": first_s},
                           "route": route.name, "seed": args.seed, "sim_frames": [int(i) for i in picks],
                           "real_frames": [f"{s}/{f:06d}" for s, f, *_ in REAL_FRAMES if (real_dir / _[0]).is_file()]})
    return 0
