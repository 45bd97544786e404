"""Dark returns in runs along a laser's sweep (``simulation.dark_return_runs``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sgm_odometry.cli.bench_sim_realism import _zero_after_zero
from sgm_odometry.simulation import LidarSimulator, SimSettings, make_route
from sgm_odometry.simulation.intensity_texture import clustered_uniform, laser_run_normal

FAST = SimSettings(neighbourhood_tiles=1, tile_cache=16)


def test_the_laser_run_is_a_unit_ar1_series_along_each_ring_and_independent_across() -> None:
    rng = np.random.default_rng(0)
    ring, col = np.meshgrid(np.arange(64), np.arange(2000), indexing="ij")
    v = laser_run_normal(ring.ravel(), col.ravel(), 64, 2000, 0.9, rng).reshape(64, 2000)
    assert abs(v.mean()) < 0.05 and abs(v.std() - 1.0) < 0.05
    along = np.corrcoef(v[:, :-1].ravel(), v[:, 1:].ravel())[0, 1]
    two = np.corrcoef(v[:, :-2].ravel(), v[:, 2:].ravel())[0, 1]
    across = np.corrcoef(v[:-1].ravel(), v[1:].ravel())[0, 1]
    assert abs(along - 0.9) < 0.02 and abs(two - 0.81) < 0.03 and abs(across) < 0.02
    assert abs(v[:, 0].std() - 1.0) < 0.2  # the series starts stationary
    with pytest.raises(ValueError):
        laser_run_normal(ring.ravel(), col.ravel(), 64, 2000, 1.0, rng)


def test_runs_cluster_thresholded_uniforms_along_rings_but_keep_the_share() -> None:
    rng = np.random.default_rng(1)
    ring, col = np.meshgrid(np.arange(64), np.arange(1024), indexing="ij")
    run = laser_run_normal(ring.ravel(), col.ravel(), 64, 1024, 0.95, rng)
    sem = np.full(run.size, 50, np.uint16)
    u = clustered_uniform(sem, None, 0, rng, coherence=0.0, laser_run=run, run_share=0.8).reshape(64, 1024)
    dark = u < 0.05
    mask = np.ones_like(dark)
    inten = np.where(dark, 0.0, 0.3)
    assert abs(dark.mean() - 0.05) < 0.01
    assert _zero_after_zero(inten, mask) > 0.4  # along a ring: runs
    assert _zero_after_zero(inten, mask, axis=-2) < 0.1  # across rings: as independent as a coin


def test_dark_patches_and_runs_are_on_by_default_and_change_only_intensities() -> None:
    assert SimSettings().dark_return_patches and SimSettings().dark_return_runs > 0
    route = make_route("test", frames=4)
    on = LidarSimulator(route, seed=1, settings=FAST).simulate(2)
    off = LidarSimulator(route, seed=1, settings=dataclasses.replace(FAST, dark_return_patches=False,
                                                                     dark_return_runs=0.0)).simulate(2)
    runs_only = LidarSimulator(route, seed=1, settings=dataclasses.replace(FAST, dark_return_patches=False)).simulate(2)
    for f in (off, runs_only):
        np.testing.assert_array_equal(on.points[:, :3], f.points[:, :3])
        np.testing.assert_array_equal(on.semantic_raw, f.semantic_raw)
    assert not np.array_equal(on.points[:, 3], off.points[:, 3])
    assert not np.array_equal(runs_only.points[:, 3], off.points[:, 3])
    for f in (on, runs_only):  # the dark share stays (up to the patches of two scans of one place: 1.5 m fields)
        assert abs(np.mean(f.points[:, 3] == 0) - np.mean(off.points[:, 3] == 0)) < 0.03
