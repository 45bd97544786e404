import numpy as np
from scipy.spatial import cKDTree

from sgm_odometry.semantics.fps import segment_fps


def reference_fps(p, k):
    """Plain FPS (python loop) starting from the point farthest from the centroid."""
    sel = [int(np.argmax(((p - p.mean(0)) ** 2).sum(1)))]
    d = ((p - p[sel[0]]) ** 2).sum(1)
    for _ in range(k - 1):
        sel.append(int(np.argmax(d)))
        d = np.minimum(d, ((p - p[sel[-1]]) ** 2).sum(1))
    return p[sel]


def covering_radius(points, samples):
    return float(cKDTree(samples).query(points)[0].max())


def test_matches_reference_fps_when_all_points_are_candidates():
    rng = np.random.default_rng(0)
    segs = [rng.normal(i * 10, 1 + i, (n, 3)).astype(np.float32) for i, n in enumerate([200, 300, 129])]
    pts = np.concatenate(segs)
    counts = np.array([len(s) for s in segs])
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    out = segment_fps(pts, starts, counts, 16, max_candidates=512)
    for i, s in enumerate(segs):
        np.testing.assert_allclose(out[i], reference_fps(s, 16), atol=1e-6)


def test_small_segments_return_all_points_cycled():
    pts = np.arange(30, dtype=np.float32).reshape(10, 3)
    out = segment_fps(pts, np.array([0, 3]), np.array([3, 7]), 8)
    assert out.shape == (2, 8, 3)
    np.testing.assert_array_equal(out[0], pts[[0, 1, 2, 0, 1, 2, 0, 1]])
    assert {tuple(r) for r in out[1]} == {tuple(r) for r in pts[3:10]}


def test_capped_candidates_cover_like_exact_fps():
    rng = np.random.default_rng(1)
    wall = (rng.random((20000, 3)) * (20.0, 0.3, 5.0)).astype(np.float32)
    approx = segment_fps(wall, np.array([0]), np.array([len(wall)]), 128, max_candidates=512)[0]
    exact = reference_fps(wall, 128)
    r_approx, r_exact = covering_radius(wall, approx), covering_radius(wall, exact)
    assert r_approx <= 1.5 * r_exact
    # samples are real points of the segment, all distinct
    assert len({tuple(r) for r in approx}) == 128
    assert np.isin(approx.view([("", approx.dtype)] * 3), wall.view([("", wall.dtype)] * 3)).all()


def test_duplicate_points_and_empty_input():
    dup = np.ones((1000, 3), dtype=np.float32)
    out = segment_fps(dup, np.array([0]), np.array([1000]), 128)
    assert out.shape == (1, 128, 3) and np.all(out == 1.0)
    assert segment_fps(np.zeros((0, 3)), np.zeros(0, int), np.zeros(0, int), 128).shape == (0, 128, 3)


def test_preferred_points_are_candidates_even_when_capped():
    rng = np.random.default_rng(2)
    outliers = np.array([[30, 0, 0], [-30, 0, 0], [0, 30, 0], [0, -30, 0], [0, 0, 30]], dtype=np.float32)
    blob = rng.normal(0, 1, (20000, 3)).astype(np.float32)
    pts = np.concatenate([outliers, blob])
    with_pref = segment_fps(pts, np.array([0]), np.array([len(pts)]), 16, max_candidates=64, n_preferred=np.array([5]))[0]
    assert {tuple(o) for o in outliers} <= {tuple(r) for r in with_pref}
    # without the hint a 64-point stride through 20005 points sees at most the first outlier
    plain = segment_fps(pts, np.array([0]), np.array([len(pts)]), 16, max_candidates=64)[0]
    assert len({tuple(o) for o in outliers} & {tuple(r) for r in plain}) <= 1
