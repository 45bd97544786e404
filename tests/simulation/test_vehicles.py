"""The simulator's vehicles: SemanticKITTI's car / truck / other-vehicle split, their shapes and parked rows."""

import numpy as np

from sgm_odometry.simulation.world import (
    CAR, MOVING_TRUCK, OTHER_VEHICLE, TRUCK, VEHICLE_KIND_EDGES, drop_overlapping, vehicle_kinds, vehicle_lengths_m,
    vehicles,
)


def _draws(kind_u: float, sub_u: float, m: int = 1) -> np.ndarray:
    u = np.full((m, 8), 0.5)
    u[:, 4], u[:, 5] = kind_u, sub_u
    return u


def _one(kind_u: float, sub_u: float, moving: bool = False):
    u = _draws(kind_u, sub_u)
    return vehicles(np.zeros((1, 2)), np.zeros(1), np.zeros(1), u, np.array([7], np.uint16), moving=moving,
                    refl_jit=np.ones(1))


def test_kind_shares_follow_the_edges():
    u = np.random.default_rng(0).uniform(0, 1, (20000, 8))
    share = np.bincount(vehicle_kinds(u), minlength=3) / u.shape[0]
    expected = np.diff([0.0, *VEHICLE_KIND_EDGES, 1.0])
    np.testing.assert_allclose(share, expected, atol=0.01)
    assert share[2] > 0.04, "trucks must be common enough to learn"


def test_one_body_vans_are_cars_and_pickups_are_trucks():
    van = _one(0.1, 0.05)
    assert set(np.unique(van.semantic)) == {CAR}
    assert np.ptp(van.vertices[:, 2]) > 1.5  # tall, unlike a sedan body
    pickup = _one(0.99, 0.1)
    assert set(np.unique(pickup.semantic)) == {TRUCK}
    x, z = pickup.vertices[:, 0], pickup.vertices[:, 2]
    assert z[x > 0].max() > z[x < -0.5].max() + 0.5, "the cabin in front stands higher than the open bed behind it"


def test_box_trucks_have_a_cab_apart_from_the_cargo_body():
    t = _one(0.99, 0.5)
    assert set(np.unique(t.semantic)) == {TRUCK}
    xs = np.unique(np.round(t.vertices[:, 0], 3))
    gaps = np.diff(xs)
    assert gaps.max() > 0.15, "a gap separates the cab from the body"
    assert abs(np.ptp(t.vertices[:, 0]) - vehicle_lengths_m(_draws(0.99, 0.5), moving=False)[0]) < 1e-3


def test_trailers_are_low_other_vehicles():
    tr = _one(0.9, 0.9)
    assert set(np.unique(tr.semantic)) == {OTHER_VEHICLE}
    assert tr.vertices[:, 2].max() < 1.35


def test_moving_labels_and_long_vehicles_only_in_traffic():
    lorry = _one(0.99, 0.9, moving=True)
    assert set(np.unique(lorry.semantic)) == {MOVING_TRUCK}
    assert np.ptp(lorry.vertices[:, 0]) > 11.0
    u = np.random.default_rng(1).uniform(0, 1, (5000, 8))
    assert vehicle_lengths_m(u, moving=False).max() < 10.5
    assert vehicle_lengths_m(u, moving=True).max() > 14.0


def test_a_long_parked_vehicle_takes_its_neighbours_places():
    xy = np.c_[np.arange(8) * 5.5, np.zeros(8)]
    lengths = np.full(8, 4.5)
    assert drop_overlapping(xy, lengths).all(), "cars 5.5 m apart all fit"
    lengths[3] = 9.0
    keep = drop_overlapping(xy, lengths)
    assert keep[3] and not keep[2] and not keep[4] and keep[[0, 1, 5, 6, 7]].all()
    k = np.flatnonzero(keep)
    for i in k:
        for j in k:
            if i < j:
                assert abs(xy[i, 0] - xy[j, 0]) >= 0.5 * (lengths[i] + lengths[j])
