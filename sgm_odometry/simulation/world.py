"""Procedural outdoor world along a route, generated lazily per square tile and deterministic per seed.

The road network is the route itself: the positions the car drives through, resampled every metre, are
street centrelines (a revisit drives the same street, so the world stays the same). Everything else is a
function of the world position only (never of the order tiles are generated in):

* fields: smooth value noise gives each place an *urbanity* (country / suburban / urban), open land (fields
  with hardly any objects, where instance-based registration must fall back to KISS-ICP) and other
  low-frequency choices (parking lane, forest); road, parking and sidewalk widths follow from the urbanity
  of the nearest road sample;
* ground: a height field mesh per tile, labelled through a 0.2 m raster (road, parking, sidewalk, terrain);
* objects: per layer (buildings, fences, hedges, trees, poles, signs, parked vehicles, ...), candidates on a
  global jittered lattice are kept when they fall in their band beside the road and win a local priority
  contest against their neighbours, so tiles agree along their borders;
* moving vehicles and pedestrians drive back and forth along stretches of the route (SemanticKITTI moving
  ids 252-259).

Instance ids (upper 16 bits of the labels) are unique within 480 m x 480 m (12 x 12 tiles of 40 m) for
static objects (1..36864), within the route for moving ones (37000..39799 cars in the ego lane, 40000..64999
the others), and identical in every frame that sees the object. A tree's trunk and crown (a sign's post and
plate) share the object's id: (semantic, instance) identifies a part.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from sgm_odometry.simulation.meshes import BOX_PLUS_X_FACE, GROUND, MeshBatch, boxes, cylinders, ellipsoids, grid, hedges

log = logging.getLogger(__name__)

# SemanticKITTI raw ids used here
ROAD, PARKING, SIDEWALK, OTHER_GROUND, TERRAIN = 40, 44, 48, 49, 72
BUILDING, FENCE, OTHER_STRUCTURE, VEGETATION, TRUNK, POLE, SIGN = 50, 51, 52, 70, 71, 80, 81
CAR, BICYCLE, TRUCK, OTHER_VEHICLE, PERSON, OTHER_OBJECT = 10, 11, 18, 20, 30, 99
MOVING_CAR, MOVING_BICYCLIST, MOVING_PERSON, MOVING_TRUCK, MOVING_OTHER_VEHICLE = 252, 253, 254, 258, 259

# material reflectivity per class (means measured on real SemanticKITTI intensities, see sensor.py; car, trunk
# and pole: means of their non-zero intensities, the zeros come from DARK_RETURN_PROB)
REFLECTIVITY: dict[int, float] = {
    ROAD: 0.24, PARKING: 0.29, SIDEWALK: 0.30, OTHER_GROUND: 0.30, TERRAIN: 0.33, BUILDING: 0.36, FENCE: 0.32,
    OTHER_STRUCTURE: 0.35, VEGETATION: 0.34, TRUNK: 0.30, POLE: 0.30, SIGN: 0.75, CAR: 0.24, BICYCLE: 0.35,
    TRUCK: 0.28, OTHER_VEHICLE: 0.24, PERSON: 0.42, OTHER_OBJECT: 0.32,
}
SIGN_BACK_REFLECTIVITY = 0.30  # the back and edges of a sign plate
# probability that a return of the material reads intensity 0 although it is detected (fractions of zero
# intensities within 20 m on the labelled real SemanticKITTI frames: specular car paint, dark bark, metal poles);
# see sensor.intensity_from_reflectivity. Moving objects use their static class's value.
DARK_RETURN_PROB: dict[int, float] = {
    ROAD: 0.04, PARKING: 0.03, SIDEWALK: 0.02, OTHER_GROUND: 0.02, TERRAIN: 0.0, BUILDING: 0.05, FENCE: 0.02,
    OTHER_STRUCTURE: 0.05, VEGETATION: 0.02, TRUNK: 0.18, POLE: 0.2, SIGN: 0.1, CAR: 0.55, BICYCLE: 0.08,
    TRUCK: 0.12, OTHER_VEHICLE: 0.12, PERSON: 0.01, OTHER_OBJECT: 0.05,
    MOVING_CAR: 0.55, MOVING_BICYCLIST: 0.08, MOVING_PERSON: 0.01, MOVING_TRUCK: 0.12, MOVING_OTHER_VEHICLE: 0.12,
}
GROUND_CLASSES = np.array([ROAD, PARKING, SIDEWALK, OTHER_GROUND, TERRAIN], dtype=np.uint16)
_RASTER_CODES = {ROAD: 0, PARKING: 1, SIDEWALK: 2, OTHER_GROUND: 3, TERRAIN: 4}

TILE_PERIOD = 12  # static instance ids repeat every 12 tiles in x and y
MOVING_ID_BASE = 40000


# --- deterministic hashing and noise ------------------------------------------------------------------


def hash_start(seed: int, layer: int) -> np.uint64:
    """The start value of :func:`hash01`'s mixing for (seed, layer) (the compiled texture kernel starts there too)."""
    with np.errstate(over="ignore"):
        return np.uint64(0x9E3779B97F4A7C15) * np.uint64((seed * 1000003 + layer * 7919 + 12345) & 0xFFFFFFFF)


def hash01(seed: int, layer: int, *keys: NDArray[np.integer]) -> NDArray[np.float64]:
    """Uniform [0,1) numbers from integer keys (broadcast), a pure function of (seed, layer, keys)."""
    with np.errstate(over="ignore"):
        h = hash_start(seed, layer)
        for k in keys:
            h = h ^ (np.asarray(k).astype(np.int64).astype(np.uint64) + np.uint64(0x632BE59BD9B4E019))
            h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
            h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
            h = h ^ (h >> np.uint64(31))
    return (h >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def value_noise(xy: NDArray[np.float64], scale_m: float, seed: int, layer: int) -> NDArray[np.float64]:
    """Smooth noise in [0,1] over the plane (bilinear with smoothstep between lattice values every scale_m)."""
    g = xy / scale_m
    i = np.floor(g).astype(np.int64)
    f = g - i
    f = f * f * (3 - 2 * f)
    ix, iy = i[:, 0], i[:, 1]
    v00 = hash01(seed, layer, ix, iy)
    v10 = hash01(seed, layer, ix + 1, iy)
    v01 = hash01(seed, layer, ix, iy + 1)
    v11 = hash01(seed, layer, ix + 1, iy + 1)
    a = v00 + (v10 - v00) * f[:, 0]
    b = v01 + (v11 - v01) * f[:, 0]
    return a + (b - a) * f[:, 1]


def class_lut(table: dict[int, float], default: float) -> NDArray[np.float32]:
    """(65536,) float32 lookup by raw semantic id: ``table``'s values, ``default`` for the other ids."""
    lut = np.full(1 << 16, default, dtype=np.float32)
    for k, v in table.items():
        lut[k] = v
    return lut


def _height_along(tree: cKDTree, xy_m: NDArray[np.float64], s_m: NDArray[np.float64], z_m: NDArray[np.float64],
                  query_xy_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """Heights [m] at (K,2) points, interpolated along arc length s_m (S,) of samples xy_m (S,2) with heights z_m (S,).

    Each point takes its nearest sample's arc length plus its offset along the local direction of the samples
    (clipped to the gap to the neighbouring samples).
    """
    if xy_m.shape[0] == 1:
        return np.full(query_xy_m.shape[0], z_m[0])
    _, i = tree.query(query_xy_m, k=1)
    nxt = np.minimum(i + 1, xy_m.shape[0] - 1)
    prv = np.maximum(i - 1, 0)
    d = xy_m[nxt] - xy_m[prv]
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    along_m = np.einsum("kd,kd->k", query_xy_m - xy_m[i], d)
    lo_m, hi_m = s_m[prv] - s_m[i], s_m[nxt] - s_m[i]
    return np.interp(s_m[i] + np.clip(along_m, lo_m, hi_m), s_m, z_m)


# --- the road network ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class RoadNetwork:
    """Street centreline samples (S) every ~1 m along the route, with per-sample street attributes.

    Attributes:
        xy: (S, 2) positions [m]; z_m: (S,) road surface height [m]; tangent: (S, 2) unit directions;
        s_m: (S,) arc length along the route [m]; urbanity: (S,) in [0, 1];
        road_half_m, parking_m, sidewalk_m: (S,) widths [m] of the road half, parking lane, sidewalk.
        curb_m: (S,) height [m] of the sidewalk's kerb above the road (None: 0.12 everywhere).
        guard_rail: (S, 2) bool, a crash barrier at the road edge on the left / right of the street (None: none).
        open_land: (S,) bool, open country (fields): hardly any objects, so few semantic instances.
        lane_offset_m: the route drives this far right of the centreline (right-hand traffic).
        height_xy, height_s_m, height_z_m: (R,2) positions, (R,) arc lengths and ground heights [m] of the route's
            own poses, from which ground_height interpolates (None: the centreline samples); height_tree indexes them.
    """

    xy: NDArray[np.float64]
    z_m: NDArray[np.float64]
    tangent: NDArray[np.float64]
    s_m: NDArray[np.float64]
    urbanity: NDArray[np.float64]
    road_half_m: NDArray[np.float64]
    parking_m: NDArray[np.float64]
    sidewalk_m: NDArray[np.float64]
    open_land: NDArray[np.bool_]
    tree: cKDTree
    lane_offset_m: float = 0.0
    height_xy: NDArray[np.float64] | None = None
    height_s_m: NDArray[np.float64] | None = None
    height_z_m: NDArray[np.float64] | None = None
    height_tree: cKDTree | None = None
    curb_m: NDArray[np.float64] | None = None
    guard_rail: NDArray[np.bool_] | None = None

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])

    def query(self, xy: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """Distance [m] to the nearest centreline sample and its index, for (K,2) points."""
        d, i = self.tree.query(xy, k=1)
        return d, i

    def edges(self, idx: NDArray[np.int64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Distances from the centreline of the road edge, the parking lane's outer edge, the sidewalk's outer edge."""
        road = self.road_half_m[idx]
        park = road + self.parking_m[idx]
        return road, park, park + self.sidewalk_m[idx]

    def ground_height(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """Road-surface height [m] at (K,2) points: the route's ground height at their arc length along it.

        Each point is projected onto the tangent of its nearest ground sample (the route's own poses where the
        network has them, else the centreline), and the height is interpolated along the arc length there (the
        along-track offset clipped to the sample gap). Unlike a mix of the nearest samples, this keeps the road
        under the sensor on steep routes (KITTI 08's first frames climb 7.5 m over 12.8 m).
        """
        if self.height_xy is None or self.height_tree is None:
            return _height_along(self.tree, self.xy, self.s_m, self.z_m, xy)
        return _height_along(self.height_tree, self.height_xy, self.height_s_m, self.height_z_m, xy)

    def at_arclength(self, s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Positions (K,2), heights (K,) and tangents (K,2) at arc lengths s (K,) [m] along the route."""
        s = np.clip(s, 0.0, self.s_m[-1])
        x = np.interp(s, self.s_m, self.xy[:, 0])
        y = np.interp(s, self.s_m, self.xy[:, 1])
        z = np.interp(s, self.s_m, self.z_m)
        tx = np.interp(s, self.s_m, self.tangent[:, 0])
        ty = np.interp(s, self.s_m, self.tangent[:, 1])
        t = np.stack([tx, ty], 1)
        t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-9)
        return np.stack([x, y], 1), z, t


def build_road_network(T_world_lidar: NDArray[np.float64], seed: int, mount_height_m: float = 1.73,
                       spacing_m: float = 1.0, lane_offset_m: float = 0.0, guard_rails: bool = False,
                       kerb_variety: bool = False) -> RoadNetwork:
    """Road centreline from the LiDAR poses (N,4,4) of the whole route (only positions are kept).

    ``guard_rails``: crash barriers along stretches of country roads and suburban streets without parking;
    ``kerb_variety``: kerbs of 8-16 cm, and sidewalks flush with the road on about a fifth of the streets (off:
    a 12 cm kerb everywhere).

    The centreline runs ``lane_offset_m`` left of the route: the ego vehicle keeps to its (right) lane, so the
    buildings, parked cars and poles on its right are nearer than those on its left, as in real drives.
    """
    p = T_world_lidar[:, :3, 3]
    # the road surface lies mount_height_m below the sensor along the sensor's up axis
    ground = p - mount_height_m * T_world_lidar[:, :3, 2]
    step = np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(step)]
    keep = np.r_[True, step > 1e-6]
    s, p, ground = s[keep], p[keep], ground[keep]
    route_xy, route_s, route_z = p[:, :2].copy(), s.copy(), ground[:, 2].copy()
    if s[-1] < spacing_m:  # a route that does not move: a short street along the sensor's heading
        h = T_world_lidar[0, :2, 0] / max(np.linalg.norm(T_world_lidar[0, :2, 0]), 1e-9)
        off = np.linspace(-20, 20, 41)[:, None]
        xy = p[0, :2] + off * h
        z = np.full(41, ground[0, 2])
        s = off[:, 0] + 20
    else:
        ss = np.arange(0.0, s[-1] + 1e-9, spacing_m)
        xy = np.stack([np.interp(ss, s, p[:, 0]), np.interp(ss, s, p[:, 1])], 1)
        z = np.interp(ss, s, ground[:, 2])
        s = ss
    tan = np.gradient(xy, axis=0) if xy.shape[0] > 1 else np.array([[1.0, 0.0]])
    tan /= np.maximum(np.linalg.norm(tan, axis=1, keepdims=True), 1e-9)
    xy = xy + lane_offset_m * np.c_[-tan[:, 1], tan[:, 0]]
    urb = 0.65 * value_noise(xy, 260.0, seed, 1) + 0.35 * value_noise(xy, 110.0, seed, 7)
    urb = np.clip((urb - 0.25) / 0.5, 0.0, 1.0)
    open_land = (urb <= 0.33) & (value_noise(xy, 240.0, seed, 6) > 0.75)
    wobble = value_noise(xy, 90.0, seed, 2)
    road_half = np.where(urb > 0.62, 3.4, np.where(urb > 0.33, 3.3, 3.0)) + 0.6 * wobble
    parking_on = value_noise(xy, 110.0, seed, 3) > np.where(urb > 0.62, 0.37, 0.53)
    parking = np.where(parking_on & (urb > 0.33), 2.1, 0.0)
    # city sidewalks 1.3-3.4 m: the facades on the right stand 5-7 m from the sensor, as in KITTI 00 and 07
    narrow = value_noise(xy, 130.0, seed, 8)
    sidewalk = np.where(urb > 0.62, 1.3 + 1.6 * narrow + 0.5 * wobble, np.where(urb > 0.33, 2.6 + 0.8 * wobble, 0.0))
    # kerbs 8-16 cm; on about a fifth of the streets the sidewalk is flush with the road (0-3 cm), as on
    # parts of real KITTI 07, where sidewalks read 0.07 m below to 0.01 m above the road next to them
    curb = None
    if kerb_variety:
        flush = value_noise(xy, 120.0, seed, 41) > 0.65
        curb = np.where(flush, 0.03 * value_noise(xy, 40.0, seed, 42), 0.08 + 0.08 * value_noise(xy, 70.0, seed, 42))
    rails = None
    if guard_rails:  # along country roads and suburban streets without parking, each side on its own stretches
        zone = (urb <= 0.62) & (parking == 0.0) & ~open_land
        rails = np.stack([zone & (value_noise(xy, 160.0, seed, 43) > 0.68),
                          zone & (value_noise(xy + 5000.0, 160.0, seed, 43) > 0.68)], axis=1)
    return RoadNetwork(xy, z, tan, s, urb, road_half, parking, sidewalk, open_land, cKDTree(xy), float(lane_offset_m),
                       height_xy=route_xy, height_s_m=route_s, height_z_m=route_z, height_tree=cKDTree(route_xy),
                       curb_m=curb, guard_rail=rails)


# --- object layers ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Layer:
    """Placement rule of one object kind.

    Candidates sit on a jittered lattice of ``cell_m``; one is kept when its distance beyond the reference
    edge (``edge``: road | park | side) lies in ``band_m``, a draw falls below ``density`` of its zone
    (country, suburban, urban), and no kept-eligible neighbour within ``spacing_m`` has a higher priority.
    ``snap_m``: move the candidate laterally to exactly this offset beyond the edge; ``snap_spread_m``: plus a
    uniform draw in [0, snap_spread_m) per object (house setbacks: front gardens of different depths).
    """

    name: str
    layer_id: int
    cell_m: float
    spacing_m: float
    edge: str
    band_m: tuple[float, float]
    density: tuple[float, float, float]
    snap_m: float | None = None
    snap_spread_m: float = 0.0


#: front gardens (``World(front_gardens=True)``): a house's snap line moves back by up to this much [m], on top of
#: its own 0-3 m setback (real front lawns behind garden fences reach 4-5 m and more, as on KITTI 07)
HOUSE_SETBACK_SPREAD_M = 4.0

LAYERS: tuple[Layer, ...] = (
    Layer("parked", 10, 1.5, 5.5, "road", (0.0, 2.5), (0.0, 0.9, 0.9), snap_m=1.05),
    Layer("driveway_car", 30, 5.0, 9.0, "side", (0.5, 6.0), (0.3, 0.35, 0.2), snap_m=3.2),
    Layer("building_urban", 11, 6.0, 7.0, "side", (0.0, 6.0), (0.0, 0.0, 1.0), snap_m=0.4),
    Layer("block", 26, 12.0, 13.0, "side", (16.0, 140.0), (0.0, 0.6, 0.9)),
    Layer("house", 12, 8.0, 12.0, "side", (2.0, 10.0), (0.3, 0.95, 0.0), snap_m=2.5),
    Layer("farm", 13, 25.0, 60.0, "side", (12.0, 45.0), (0.12, 0.0, 0.0)),
    Layer("fence", 14, 6.0, 9.0, "side", (0.0, 3.0), (0.25, 0.55, 0.05), snap_m=1.0),
    Layer("hedge", 15, 4.0, 5.0, "side", (0.3, 3.5), (0.5, 0.9, 0.45), snap_m=1.0),
    Layer("street_tree", 16, 4.0, 9.0, "park", (0.0, 3.0), (0.0, 0.5, 0.5), snap_m=0.7),
    Layer("treeline", 27, 4.0, 6.5, "side", (1.5, 7.0), (0.75, 0.2, 0.0)),
    Layer("garden_tree", 17, 5.0, 5.0, "side", (1.0, 60.0), (0.0, 0.42, 0.15)),
    Layer("wood", 18, 4.5, 4.2, "side", (3.0, 120.0), (0.75, 0.45, 0.0)),
    Layer("far_trees", 28, 3.5, 3.0, "side", (50.0, 64.0), (0.95, 0.0, 0.0)),
    Layer("bush", 19, 4.0, 3.5, "side", (0.5, 12.0), (0.45, 0.35, 0.0)),
    Layer("pole", 20, 5.0, 11.0, "park", (0.0, 3.0), (0.0, 0.85, 0.9), snap_m=0.45),
    Layer("utility_pole", 21, 8.0, 22.0, "road", (0.0, 4.0), (0.6, 0.0, 0.0), snap_m=2.0),
    Layer("sign", 22, 6.0, 15.0, "park", (0.0, 3.0), (0.4, 0.55, 0.65), snap_m=0.35),
    Layer("person", 23, 4.0, 2.0, "park", (0.5, 3.5), (0.0, 0.03, 0.12)),
    Layer("bicycle", 24, 4.0, 2.0, "park", (0.4, 1.6), (0.0, 0.02, 0.08)),
    Layer("object", 25, 4.0, 4.0, "park", (0.3, 3.0), (0.02, 0.06, 0.12)),
)


OPEN_LAND_LAYERS = frozenset({"utility_pole", "fence", "far_trees"})


def _zone(urbanity: NDArray[np.float64]) -> NDArray[np.int64]:
    """0 country, 1 suburban, 2 urban."""
    return np.where(urbanity > 0.62, 2, np.where(urbanity > 0.33, 1, 0))


@dataclass
class Placement:
    """Kept candidates of one layer inside one tile."""

    xy: NDArray[np.float64]  # (M,2) position (snapped)
    yaw: NDArray[np.float64]  # (M,) along the street
    normal: NDArray[np.float64]  # (M,2) unit vector pointing away from the street
    zone: NDArray[np.int64]
    rnd: NDArray[np.float64]  # (M, 8) per-object uniform numbers for sizes etc.
    side_edge: NDArray[np.float64]  # (M,) sidewalk outer-edge distance of the nearest sample
    gap_m: NDArray[np.float64] | None = None  # (M,) distance [m] to the nearest other kept object of the layer


def place_layer(road: RoadNetwork, layer: Layer, seed: int, x0: float, y0: float, size_m: float) -> Placement:
    """Candidates of ``layer`` kept inside the tile [x0, x0+size) x [y0, y0+size)."""
    margin = layer.spacing_m + layer.cell_m + (layer.snap_m or 0.0) + layer.snap_spread_m + 3.0
    c = layer.cell_m
    ix = np.arange(int(np.floor((x0 - margin) / c)), int(np.floor((x0 + size_m + margin) / c)) + 1)
    iy = np.arange(int(np.floor((y0 - margin) / c)), int(np.floor((y0 + size_m + margin) / c)) + 1)
    gx, gy = np.meshgrid(ix, iy, indexing="ij")
    gx, gy = gx.ravel(), gy.ravel()
    lid = layer.layer_id
    xy = np.stack([(gx + hash01(seed, lid, gx, gy, 0)) * c, (gy + hash01(seed, lid, gx, gy, 1)) * c], 1)
    prio = hash01(seed, lid, gx, gy, 2)
    draw = hash01(seed, lid, gx, gy, 3)
    d, idx = road.query(xy)
    e_road, e_park, e_side = road.edges(idx)
    ref = {"road": e_road, "park": e_park, "side": e_side}[layer.edge]
    beyond = d - ref
    zone = _zone(road.urbanity[idx])
    ok = (beyond >= layer.band_m[0]) & (beyond <= layer.band_m[1]) & (draw < np.asarray(layer.density)[zone])
    if layer.name == "far_trees":  # tree lines beyond the 50 m label range close the horizon of open fields
        ok &= road.open_land[idx]
    elif layer.name not in OPEN_LAND_LAYERS:  # fields: only the odd fence and utility pole
        ok &= ~road.open_land[idx]
    elif layer.name == "fence":
        ok &= ~road.open_land[idx] | (draw < 0.08)
    if layer.name == "parked":
        ok &= road.parking_m[idx] > 0
    if layer.name == "wood":  # woods are patches: a low-frequency forest field decides where
        ok &= value_noise(xy, 140.0, seed, 4) > np.where(zone == 0, 0.3, 0.55)
    normal = (xy - road.xy[idx]) / np.maximum(d, 1e-6)[:, None]
    if layer.snap_m is not None:
        snap = ref + layer.snap_m
        if layer.snap_spread_m > 0:
            snap = snap + layer.snap_spread_m * hash01(seed, lid, gx, gy, 4)
        xy = road.xy[idx] + normal * snap[:, None]
    sel = np.flatnonzero(ok)
    if sel.size == 0:
        return Placement(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros((0, 8)), np.zeros(0),
                         np.zeros(0))
    pts, pr = xy[sel], prio[sel]
    tree = cKDTree(pts)
    pairs = tree.query_pairs(layer.spacing_m, output_type="ndarray")
    win = np.ones(sel.size, dtype=bool)
    if pairs.size:
        lose = np.where(pr[pairs[:, 0]] < pr[pairs[:, 1]], pairs[:, 0], pairs[:, 1])
        win[lose] = False
    inside = (pts[:, 0] >= x0) & (pts[:, 0] < x0 + size_m) & (pts[:, 1] >= y0) & (pts[:, 1] < y0 + size_m)
    keep = sel[win & inside]
    # distance to the nearest other winner (margin winners included, so tiles agree along their borders)
    wpts = pts[win]
    if wpts.shape[0] > 1:
        gd, _ = cKDTree(wpts).query(pts[win & inside], k=2)
        gap = gd[:, 1]
    else:
        gap = np.full(int((win & inside).sum()), np.inf)
    # a second query at the final position: the nearest sample may differ after snapping
    t = road.tangent[idx[keep]]
    rnd = np.stack([hash01(seed, lid, gx[keep], gy[keep], 10 + j) for j in range(8)], 1)
    return Placement(xy[keep], np.arctan2(t[:, 1], t[:, 0]), normal[keep], zone[keep], rnd, e_side[keep], gap)


# --- tiles --------------------------------------------------------------------------------------------


@dataclass
class Tile:
    """Static content of one tile: a merged mesh and the ground-class raster."""

    ix: int
    iy: int
    mesh: MeshBatch
    raster: NDArray[np.uint8]  # (n, n) ground class codes (index into GROUND_CLASSES), row = y, col = x
    n_objects: int


class World:
    """Lazily generated world along a road network. Tiles are kept in an LRU cache of ``tile_cache`` tiles.

    Args:
        road: the street network (from :func:`build_road_network`).
        seed: world seed.
        tile_size_m: tile side [m].
        raster_res_m: ground-label raster resolution [m].
        stuff_instance_ids: give buildings, fences, vegetation, trunks, poles and signs instance ids too
            (SemanticKITTI gives ids to vehicles and people only).
        moving_objects: traffic and pedestrians that move between scans.
        lumpy_hedges: hedges as rows of irregular lumps (:func:`hedges`) instead of flat boxes.
        front_gardens: houses stand 2.5-9.5 m behind the sidewalk (:data:`HOUSE_SETBACK_SPREAD_M`) instead of
            2.5-5.5 m, so there are deeper lawns behind the garden fences.
        picket_fences: half the low garden fences are see-through railings and picket fences (thin, negative
            reflectivity; which rays return is decided by ``fences.picket_returns``) instead of low walls.
    """

    def __init__(self, road: RoadNetwork, seed: int, tile_size_m: float = 40.0, raster_res_m: float = 0.2,
                 ground_step_m: float = 2.0, tile_cache: int = 96, stuff_instance_ids: bool = True,
                 moving_objects: bool = True, lumpy_hedges: bool = False, front_gardens: bool = False,
                 picket_fences: bool = False) -> None:
        self.road = road
        self.seed = int(seed)
        self.tile_size_m = float(tile_size_m)
        self.raster_res_m = float(raster_res_m)
        self.ground_step_m = float(ground_step_m)
        self.tile_cache = int(tile_cache)
        self.stuff_instance_ids = stuff_instance_ids
        self.moving_objects = moving_objects
        self.lumpy_hedges = lumpy_hedges
        self.front_gardens = front_gardens
        self.picket_fences = picket_fences
        self._layers = tuple(replace(L, snap_spread_m=HOUSE_SETBACK_SPREAD_M) if front_gardens and L.name == "house" else L
                             for L in LAYERS)
        self._tiles: OrderedDict[tuple[int, int], Tile] = OrderedDict()
        self._movers: dict[int, dict[str, NDArray[np.float64]]] = {}
        self._rail_lines = self._rail_polylines()

    # -- tiles ---------------------------------------------------------------------------------------

    def tile_index(self, xy: NDArray[np.float64]) -> tuple[int, int]:
        return int(np.floor(xy[0] / self.tile_size_m)), int(np.floor(xy[1] / self.tile_size_m))

    def tile(self, ix: int, iy: int) -> Tile:
        key = (ix, iy)
        t = self._tiles.get(key)
        if t is not None:
            self._tiles.move_to_end(key)
            return t
        t = self._make_tile(ix, iy)
        self._tiles[key] = t
        while len(self._tiles) > self.tile_cache:
            self._tiles.popitem(last=False)
        return t

    def _terrain_height(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        d, idx = self.road.query(xy)
        _, _, e_side = self.road.edges(idx)
        base = self.road.ground_height(xy)
        # off the street the land rolls gently (embankments, fields); sidewalks sit on the street's kerb
        off = np.clip((d - e_side - 6.0) / 25.0, 0.0, 1.0)
        hills = (value_noise(xy, 60.0, self.seed, 5) - 0.5) * 5.0
        kerb = 0.12 if self.road.curb_m is None else self.road.curb_m[idx]
        curb = np.where((d > self.road.road_half_m[idx] + self.road.parking_m[idx]) & (self.road.sidewalk_m[idx] > 0), kerb, 0.0)
        # and rises away from the streets (valleys, embankments): the view is closed like in real scans
        rise = 5.0 * np.clip((d - e_side - 20.0) / 80.0, 0.0, 1.0)
        # beyond the 50 m label range hills close the horizon (real scans end at ~80 m)
        rise = rise + 9.0 * np.clip((d - e_side - 45.0) / 30.0, 0.0, 1.0)
        return base + off * hills + rise + curb

    def _ground_codes(self, xy: NDArray[np.float64]) -> NDArray[np.uint8]:
        d, idx = self.road.query(xy)
        e_road, e_park, e_side = self.road.edges(idx)
        zone = _zone(self.road.urbanity[idx])
        code = np.full(xy.shape[0], _RASTER_CODES[TERRAIN], dtype=np.uint8)
        # urban blocks: paved to the building line (sidewalk); elsewhere lawns / fields (terrain)
        urban_paved = (zone == 2) & (d <= e_side + 3.0)
        code[urban_paved] = _RASTER_CODES[SIDEWALK]
        code[(d <= e_side) & (self.road.sidewalk_m[idx] > 0)] = _RASTER_CODES[SIDEWALK]
        # driveways (suburban, parking) and crossings (urban, road) break the sidewalks into segments
        paved = (code == _RASTER_CODES[SIDEWALK]) & (d > e_park)
        if np.any(paved):
            k = idx[paved]
            rel = xy[paved] - self.road.xy[k]
            t = self.road.tangent[k]
            s_along = self.road.s_m[k] + rel[:, 0] * t[:, 0] + rel[:, 1] * t[:, 1]
            side = (t[:, 0] * rel[:, 1] - t[:, 1] * rel[:, 0]) > 0
            seg_m = np.where(zone[paved] == 2, 26.0, 17.0)
            seg = np.floor(s_along / seg_m).astype(np.int64)
            centre = (seg + 0.2 + 0.6 * hash01(self.seed, 31, seg, side)) * seg_m
            width = np.where(zone[paved] == 2, 5.0, 3.2 + 1.2 * hash01(self.seed, 32, seg, side))
            cut = np.abs(s_along - centre) < 0.5 * width
            sub = np.flatnonzero(paved)[cut]
            code[sub] = np.where(zone[paved][cut] == 2, _RASTER_CODES[ROAD], _RASTER_CODES[PARKING])
        code[d <= e_park] = _RASTER_CODES[PARKING]
        code[d <= e_road] = _RASTER_CODES[ROAD]
        # country lanes have a gravel shoulder (other-ground)
        code[(zone == 0) & (d > e_road) & (d <= e_road + 0.8) & ~self.road.open_land[idx]] = _RASTER_CODES[OTHER_GROUND]
        return code

    def _instance_ids(self, ix: int, iy: int, n: int) -> NDArray[np.uint16]:
        base = ((ix % TILE_PERIOD) * TILE_PERIOD + (iy % TILE_PERIOD)) * 256
        if n > 255:
            log.warning("tile (%d, %d) holds %d objects; instance ids beyond 255 repeat within the tile", ix, iy, n)
        return (1 + base + (np.arange(n) % 255)).astype(np.uint16)

    def _make_tile(self, ix: int, iy: int) -> Tile:
        T = self.tile_size_m
        x0, y0 = ix * T, iy * T
        rng = np.random.default_rng([self.seed, 77, ix + (1 << 20), iy + (1 << 20)])
        parts: list[MeshBatch] = [grid(x0, y0, T, self.ground_step_m, self._terrain_height)]
        objs: list[tuple[str, Placement]] = [(L.name, place_layer(self.road, L, self.seed, x0, y0, T)) for L in self._layers]
        n_total = sum(p.xy.shape[0] for _, p in objs)
        rails = self._guard_rails(x0, y0, T)
        ids = self._instance_ids(ix, iy, n_total + len(rails))
        for j, rail in enumerate(rails):  # one instance per side
            rail.instance[:] = self._sid(ids[n_total + j])
            parts.append(rail)
        k = 0
        for name, p in objs:
            m = p.xy.shape[0]
            if m == 0:
                continue
            parts.append(self._build(name, p, ids[k:k + m], rng))
            k += m
        mesh = MeshBatch.concat(parts)
        n = int(round(T / self.raster_res_m))
        c = x0 + (np.arange(n) + 0.5) * self.raster_res_m
        r = y0 + (np.arange(n) + 0.5) * self.raster_res_m
        gx, gy = np.meshgrid(c, r, indexing="xy")
        raster = self._ground_codes(np.stack([gx.ravel(), gy.ravel()], 1)).reshape(n, n)
        return Tile(ix, iy, mesh, raster, n_total)

    #: crash barrier: a W-beam 0.32 m tall at 0.42-0.74 m on posts every 2 m, 0.5 m beyond the road edge
    RAIL_OFFSET_M, RAIL_BOTTOM_M, RAIL_BEAM_M, RAIL_POST_M = 0.5, 0.42, 0.32, 0.74

    def _rail_polylines(self) -> list[tuple[NDArray[np.float64], NDArray[np.int64]]]:
        """Per side of the street (left, right) with a barrier anywhere: the barrier line (S,2) beside every
        centreline sample and the indices (K,) of the samples that start a beam (both ends on a barrier stretch)."""
        road = self.road
        if road.guard_rail is None or road.xy.shape[0] < 2:
            return []
        lines = []
        for side, sign in ((0, 1.0), (1, -1.0)):
            normal = np.c_[-road.tangent[:, 1], road.tangent[:, 0]] * sign
            p = road.xy + normal * (road.road_half_m + self.RAIL_OFFSET_M)[:, None]
            on = road.guard_rail[:, side]
            lines.append((p, np.flatnonzero(on[:-1] & on[1:])))
        return lines

    def _guard_rails(self, x0: float, y0: float, size_m: float) -> list[MeshBatch]:
        """Crash barriers (SemanticKITTI: fence) of the tile [x0, x0+size)^2, one mesh per side that has any.

        One beam box per pair of consecutive centreline samples where ``road.guard_rail`` holds for both (kept
        by the tile holding the beam's middle, left out where it would stand on another street of the route),
        following the street's curves; a post at every second sample.
        """
        road = self.road
        out = []
        for p, seg in self._rail_lines:
            mid = 0.5 * (p[seg] + p[seg + 1])
            inside = (mid[:, 0] >= x0) & (mid[:, 0] < x0 + size_m) & (mid[:, 1] >= y0) & (mid[:, 1] < y0 + size_m)
            seg, mid = seg[inside], mid[inside]
            dq, iq = road.query(mid)  # where another street of the route crosses, the barrier stops at its kerb
            clear = dq >= road.road_half_m[iq] + 0.3
            seg, mid = seg[clear], mid[clear]
            if seg.size == 0:
                continue
            d = p[seg + 1] - p[seg]
            length = np.linalg.norm(d, axis=1) + 0.02
            yaw = np.arctan2(d[:, 1], d[:, 0])
            z = self._terrain_height(mid)
            n = seg.size
            beams = boxes(np.c_[mid, z + self.RAIL_BOTTOM_M], np.c_[length, np.full(n, 0.08), np.full(n, self.RAIL_BEAM_M)],
                          yaw, FENCE, 0, REFLECTIVITY[FENCE] * 1.2)
            even = seg % 2 == 0
            post = seg[even]
            zp = self._terrain_height(p[post])
            posts = boxes(np.c_[p[post], zp], np.c_[np.full(post.size, 0.1), np.full(post.size, 0.12),
                                                      np.full(post.size, self.RAIL_POST_M)], yaw[even], FENCE, 0,
                          REFLECTIVITY[FENCE])
            out.append(MeshBatch.concat([beams, posts]))
        return out

    def _sid(self, ids: NDArray[np.uint16]) -> NDArray[np.uint16] | int:
        return ids if self.stuff_instance_ids else 0

    def _build(self, name: str, p: Placement, ids: NDArray[np.uint16], rng: np.random.Generator) -> MeshBatch:
        """Meshes of the placed objects of one layer (all instances at once)."""
        m = p.xy.shape[0]
        u = p.rnd
        z = self.road.ground_height(p.xy)
        z_t = self._terrain_height(p.xy)
        refl_jit = 0.85 + 0.3 * u[:, 7]
        if name == "parked":  # in a row along the kerb: a long vehicle takes its neighbours' places
            k = drop_overlapping(p.xy, vehicle_lengths_m(u, moving=False))
            return vehicles(p.xy[k], z[k], (p.yaw + np.where(u[:, 6] < 0.5, 0.0, np.pi))[k], u[k], ids[k], moving=False,
                            refl_jit=refl_jit[k])
        if name == "driveway_car":  # parked on driveways / forecourts beyond the sidewalk, nose to the street
            return vehicles(p.xy, z_t, p.yaw + np.where(u[:, 6] < 0.5, 0.5, -0.5) * np.pi, u, ids, moving=False,
                            refl_jit=refl_jit)
        if name in ("building_urban", "block", "house", "farm"):
            if name in ("building_urban", "block"):
                along, depth, h = 10 + 18 * u[:, 0], 10 + 10 * u[:, 1], 7 + 17 * u[:, 2] ** 1.5
            elif name == "house":
                along, depth, h = 8 + 7 * u[:, 0], 7 + 6 * u[:, 1], 5.0 + 5.0 * u[:, 2]
            else:
                along, depth, h = 10 + 20 * u[:, 0], 8 + 12 * u[:, 1], 4 + 5 * u[:, 2]
            if name in ("building_urban", "house") and p.gap_m is not None:
                # keep a passage (>= 3 m) to the neighbours so that buildings stay separate instances
                along = np.clip(np.minimum(along, p.gap_m - 3.0), 4.0, None)
            setback = np.where(name == "house", 3.0, 0.6) * u[:, 5]
            centre = p.xy + p.normal * (depth / 2 + setback)[:, None]
            ok = self._clear_of_streets(centre, p.yaw, along, depth)
            mb = boxes(np.c_[centre, z_t - 0.3][ok], np.c_[along, depth, h + 0.3][ok], p.yaw[ok], BUILDING,
                       self._sid(ids)[ok] if self.stuff_instance_ids else 0, REFLECTIVITY[BUILDING] * refl_jit[ok])
            # some urban buildings get a lower wing set further back (L-shaped blocks)
            wing = ok & (u[:, 3] < 0.35) & (name != "farm")
            if np.any(wing):
                c2 = centre + p.normal * (0.5 * depth)[:, None] + np.c_[np.cos(p.yaw), np.sin(p.yaw)] * (0.25 * along)[:, None]
                ok2 = wing & self._clear_of_streets(c2, p.yaw, 0.5 * along, depth)
                mb = MeshBatch.concat([mb, boxes(np.c_[c2, z_t - 0.3][ok2], np.c_[0.5 * along, depth, 0.6 * h + 0.3][ok2],
                                                 p.yaw[ok2], BUILDING, self._sid(ids)[ok2] if self.stuff_instance_ids else 0,
                                                 REFLECTIVITY[BUILDING] * refl_jit[ok2])])
            return mb
        if name == "fence":
            # SemanticKITTI's fence class also holds low walls and crash barriers along the road: 40 % of them
            low = u[:, 2] < 0.4
            length = 6 + 10 * u[:, 0]
            h = np.where(low, 0.4 + 0.6 * u[:, 1], 1.0 + 0.9 * u[:, 1])
            # most tall ones (80 %) are wire mesh or railings: see-through (negative reflectivity, like glass;
            # real fences read as rough as hedges along a ring, with many returns from behind them)
            mesh = ~low & (u[:, 4] < 0.8)
            if self.picket_fences:  # and half the low ones: garden railings and picket fences, not walls
                mesh |= low & (u[:, 5] < 0.5)
            thick = np.where(low & ~mesh, 0.12 + 0.2 * u[:, 3], 0.08)
            refl = REFLECTIVITY[FENCE] * refl_jit * np.where(mesh, -1.0, 1.0)
            return boxes(np.c_[p.xy, z_t], np.c_[length, thick, h], p.yaw, FENCE, self._sid(ids), refl)
        if name == "hedge":
            length, h, w = 4 + 7 * u[:, 0], 1.1 + 1.1 * u[:, 1], 0.8 + 0.6 * u[:, 2]
            if self.lumpy_hedges and m:  # own draws, so the other layers' meshes do not change with the switch
                lumps = np.random.default_rng([self.seed, 79, int(ids[0])])
                return hedges(np.c_[p.xy, z_t], np.c_[length, w, h], p.yaw, VEGETATION, self._sid(ids),
                              REFLECTIVITY[VEGETATION] * refl_jit, lumps)
            return boxes(np.c_[p.xy, z_t], np.c_[length, w, h], p.yaw, VEGETATION, self._sid(ids), REFLECTIVITY[VEGETATION] * refl_jit)
        if name in ("street_tree", "garden_tree", "wood", "treeline", "far_trees"):
            trunk_h = 1.3 + 1.7 * u[:, 0]
            trunk_r = 0.1 + 0.15 * u[:, 1]
            crown_r = 2.0 + 2.8 * u[:, 2]
            if name == "street_tree":  # crowns may overhang the road, but only well above a car's roof
                trunk_h, crown_r = 3.2 + 1.5 * u[:, 0], 1.8 + 1.6 * u[:, 2]
            crown_h = crown_r * (0.8 + 0.6 * u[:, 3])
            base = np.c_[p.xy, z_t - 0.1]
            tr = cylinders(base, trunk_r, trunk_h + 0.5 * crown_h + 0.1, TRUNK, self._sid(ids), REFLECTIVITY[TRUNK] * refl_jit)
            centre = np.c_[p.xy, z_t + trunk_h + crown_h]
            cr = ellipsoids(centre, np.c_[crown_r, crown_r * (0.8 + 0.3 * u[:, 4]), crown_h], 2 * np.pi * u[:, 5],
                            VEGETATION, self._sid(ids), REFLECTIVITY[VEGETATION] * refl_jit, rng)
            return MeshBatch.concat([tr, cr])
        if name == "bush":
            r = 0.5 + 1.0 * u[:, 0]
            centre = np.c_[p.xy, z_t + 0.6 * r]
            return ellipsoids(centre, np.c_[r, r * (0.7 + 0.5 * u[:, 1]), 0.8 * r], 2 * np.pi * u[:, 2], VEGETATION,
                              self._sid(ids), REFLECTIVITY[VEGETATION] * refl_jit, rng, roughness=0.25)
        if name in ("pole", "utility_pole"):
            # street-light and sign poles 7-15 cm across (real SemanticKITTI poles show a ~5 cm chord at 3-25 m:
            # about half of the 17 cm of session 1-10's poles, which looked like trunks), wooden poles 20-30 cm
            r = (0.035 + 0.04 * u[:, 0]) if name == "pole" else (0.10 + 0.05 * u[:, 0])
            h = (5.0 + 4.0 * u[:, 1]) if name == "pole" else (7.0 + 3.0 * u[:, 1])
            return cylinders(np.c_[p.xy, z_t - 0.1], r, h, POLE, self._sid(ids), REFLECTIVITY[POLE] * refl_jit)
        if name == "sign":
            h = 2.1 + 0.8 * u[:, 0]
            post = cylinders(np.c_[p.xy, z_t - 0.1], np.full(m, 0.04), h, POLE, self._sid(ids), REFLECTIVITY[POLE])
            w = 0.7 + 0.6 * u[:, 1]
            hh = 0.7 + 0.6 * u[:, 2]
            face_yaw = p.yaw + np.where(u[:, 3] < 0.5, 0.0, np.pi)
            plate = boxes(np.c_[p.xy, z_t + h - 0.1] + np.c_[np.zeros((m, 2)), np.zeros(m)], np.c_[np.full(m, 0.05), w, hh],
                          face_yaw, SIGN, self._sid(ids), REFLECTIVITY[SIGN] * refl_jit)
            # only the front face is retroreflective; the back and the edges are painted metal (real sign
            # intensities: median 0.32, a tail to 0.97)
            front = np.tile(BOX_PLUS_X_FACE, m)
            plate.reflectivity = np.where(front, plate.reflectivity, np.float32(SIGN_BACK_REFLECTIVITY)).astype(np.float32)
            return MeshBatch.concat([post, plate])
        if name == "person":
            return people(p.xy, z_t, u, ids, moving=False)
        if name == "bicycle":
            return boxes(np.c_[p.xy, z_t + 0.25], np.c_[np.full(m, 1.7), np.full(m, 0.45), np.full(m, 0.8)], p.yaw,
                         BICYCLE, ids, REFLECTIVITY[BICYCLE] * refl_jit)
        if name == "object":
            s = 0.5 + 0.8 * u[:, 0]
            return boxes(np.c_[p.xy, z_t], np.c_[s, s * (0.6 + 0.6 * u[:, 1]), 0.8 + 0.6 * u[:, 2]], p.yaw, OTHER_OBJECT,
                         ids, REFLECTIVITY[OTHER_OBJECT] * refl_jit)
        raise ValueError(f"unknown layer {name}")

    def _clear_of_streets(self, centre: NDArray[np.float64], yaw: NDArray[np.float64], along: NDArray[np.float64],
                          depth: NDArray[np.float64]) -> NDArray[np.bool_]:
        """True where a footprint (corners and edge midpoints) stays beyond every street's sidewalk."""
        if centre.shape[0] == 0:
            return np.zeros(0, dtype=bool)
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        fx = np.array([-0.5, 0.0, 0.5, -0.5, 0.5, -0.5, 0.0, 0.5])[None, :] * along[:, None]
        fy = np.array([-0.5, -0.5, -0.5, 0.0, 0.0, 0.5, 0.5, 0.5])[None, :] * depth[:, None]
        px = centre[:, :1] + c * fx - s * fy
        py = centre[:, 1:] + s * fx + c * fy
        pts = np.stack([px.ravel(), py.ravel()], 1)
        d, idx = self.road.query(pts)
        _, _, e_side = self.road.edges(idx)
        return np.all((d - e_side).reshape(-1, 8) > 0.2, axis=1)

    # -- moving objects ------------------------------------------------------------------------------

    _SLOT_M = 60.0

    def _slot_movers(self, slot: int) -> dict[str, NDArray[np.float64]]:
        """Moving objects whose stretch starts in route slot ``slot`` (60 m of arc length)."""
        got = self._movers.get(slot)
        if got is not None:
            return got
        rng = np.random.default_rng([self.seed, 91, slot])
        s0 = slot * self._SLOT_M
        _, idx = self.road.query(self.road.at_arclength(np.array([s0 + 30.0]))[0])
        zone = int(_zone(self.road.urbanity[idx])[0])
        n_veh = rng.poisson((0.12, 0.2, 0.3)[zone])
        n_ped = rng.poisson((0.0, 0.3, 1.2)[zone])
        n = n_veh + n_ped
        kind = np.r_[np.zeros(n_veh), np.ones(n_ped)]  # 0 vehicle, 1 pedestrian
        out = {
            "kind": kind,
            "start": s0 + rng.uniform(0, self._SLOT_M, n),
            "length": np.where(kind == 0, rng.uniform(60, 160, n), rng.uniform(10, 30, n)),
            "speed": np.where(kind == 0, rng.uniform(4, 11, n), rng.uniform(0.8, 1.6, n)),
            "phase": rng.uniform(0, 1, n),
            "side": np.where(rng.uniform(0, 1, n) < 0.5, -1.0, 1.0),
            "u": rng.uniform(0, 1, (n, 8)),
            "id": (MOVING_ID_BASE + (slot % 2500) * 10 + np.arange(n) % 10).astype(np.float64),
        }
        self._movers[slot] = out
        if len(self._movers) > 4096:
            self._movers.pop(next(iter(self._movers)))
        return out

    def moving_mesh(self, t_s: float, s_route_m: float, ego_xy: NDArray[np.float64], reach_m: float = 220.0) -> MeshBatch:
        """Meshes of the moving objects at time ``t_s`` near route arc length ``s_route_m``.

        Objects move back and forth over their stretch; those within 5 m of the ego position are left out.
        """
        if not self.moving_objects:
            return MeshBatch.empty()
        lo = int(np.floor((s_route_m - reach_m) / self._SLOT_M))
        hi = int(np.floor((s_route_m + reach_m) / self._SLOT_M))
        n_slots = int(np.ceil(self.road.length_m / self._SLOT_M))
        slots = [k for k in range(max(lo, 0), min(hi, n_slots) + 1)]
        ms = [self._slot_movers(k) for k in slots]
        lead = self._lane_traffic(t_s, s_route_m, ego_xy)
        if not ms or sum(m["kind"].size for m in ms) == 0:
            return lead
        M = {k: np.concatenate([m[k] for m in ms]) for k in ms[0]}
        period = 2.0 * M["length"] / M["speed"]
        ph = (t_s / period + M["phase"]) % 1.0
        forward = ph < 0.5
        frac = np.where(forward, 2 * ph, 2 - 2 * ph)
        s = M["start"] + frac * M["length"]
        xy, z, tan = self.road.at_arclength(s)
        _, idx = self.road.query(xy)
        e_road, e_park, _ = self.road.edges(idx)
        normal = np.c_[-tan[:, 1], tan[:, 0]] * M["side"][:, None]
        # vehicles use the other lane (3.3 m left of the route, both directions), pedestrians the sidewalks
        side = np.where(M["kind"] == 0, 1.0, M["side"])
        normal = np.c_[-tan[:, 1], tan[:, 0]] * side[:, None]
        lane = 3.3 - self.road.lane_offset_m
        lateral = np.where(M["kind"] == 0, lane + 0.3 * (M["u"][:, 6] - 0.5), e_park + 1.3)
        pos = xy + normal * lateral[:, None]
        yaw = np.arctan2(tan[:, 1], tan[:, 0]) + np.where(forward, 0.0, np.pi)
        far = np.linalg.norm(pos - ego_xy[None, :2], axis=1) > 5.0
        veh = far & (M["kind"] == 0)
        ped = far & (M["kind"] == 1)
        z_pos = self.road.ground_height(pos)
        parts = [
            vehicles(pos[veh], z_pos[veh], yaw[veh], M["u"][veh], M["id"][veh].astype(np.uint16), moving=True,
                     refl_jit=0.85 + 0.3 * M["u"][veh][:, 7]),
            people(pos[ped], z_pos[ped] + np.where(e_park[ped] > e_road[ped], 0.12, 0.0), M["u"][ped],
                   M["id"][ped].astype(np.uint16), moving=True),
            lead,
        ]
        return MeshBatch.concat(parts)

    _LANE_WINDOW_S = 30.0

    def _lane_traffic(self, t_s: float, s_route_m: float, ego_xy: NDArray[np.float64]) -> MeshBatch:
        """A car ahead of and one behind the ego in its own lane, in 30 s windows (present by chance).

        In each window the gap closes from 90 m to its minimum (12-35 m) and opens again, so cars come and go
        far away, where the sensor hardly sees them.
        """
        k = int(np.floor(t_s / self._LANE_WINDOW_S))
        tau = (t_s - k * self._LANE_WINDOW_S) / self._LANE_WINDOW_S
        rng = np.random.default_rng([self.seed, 93, k])
        present = rng.uniform(0, 1, 2) < np.array([0.35, 0.2])  # ahead, behind
        gmin = rng.uniform(12.0, 35.0, 2)
        u = rng.uniform(0, 1, (2, 8))
        gap = gmin + (90.0 - gmin) * (1.0 - np.sin(np.pi * tau))
        s = s_route_m + np.array([1.0, -1.0]) * gap
        ok = present & (s > 0) & (s < self.road.length_m)
        if not np.any(ok):
            return MeshBatch.empty()
        xy, _, tan = self.road.at_arclength(s[ok])
        xy = xy - self.road.lane_offset_m * np.c_[-tan[:, 1], tan[:, 0]]  # in the ego's lane
        far = np.linalg.norm(xy - ego_xy[None, :2], axis=1) > 8.0
        xy, tan, u = xy[far], tan[far], u[ok][far]
        ids = (37000 + (k % 1400) * 2 + np.flatnonzero(ok)[far]).astype(np.uint16)
        return vehicles(xy, self.road.ground_height(xy), np.arctan2(tan[:, 1], tan[:, 0]), u, ids, moving=True,
                        refl_jit=0.85 + 0.3 * u[:, 7])


# shares of the vehicle kinds, drawn from ``u[:, 4]``: SemanticKITTI's car (incl. one-body vans), other-vehicle
# (buses, caravans, trailers) and truck (a body separate from the cabin: pickups, box trucks, articulated lorries).
# Trucks and other vehicles are over-represented against real streets so that the segmenter sees enough of them.
VEHICLE_KIND_EDGES = (0.88, 0.94)
_VAN, _BUS, _CARAVAN, _PICKUP, _LORRY = 0.15, 0.3, 0.6, 0.35, 0.8  # sub-kind edges on u[:, 5]


def vehicle_kinds(u: NDArray[np.float64]) -> NDArray[np.int64]:
    """(M,) 0 car, 1 other-vehicle, 2 truck from the draws u (M,8)."""
    return np.digitize(u[:, 4], VEHICLE_KIND_EDGES)


def vehicle_lengths_m(u: NDArray[np.float64], moving: bool) -> NDArray[np.float64]:
    """(M,) overall length [m] of the vehicles ``vehicles`` builds from the draws u (M,8).

    Parked buses and lorries are not built: parked, those draws give minibuses (6.5-8 m) and box trucks.
    """
    kind, sub, w = vehicle_kinds(u), u[:, 5], u[:, 0]
    car = np.where(sub < _VAN, 4.6 + 0.9 * w, 3.9 + 0.8 * w)
    bus = 10.0 + 2.5 * w if moving else 6.5 + 1.5 * w
    other = np.where(sub < _BUS, bus, np.where(sub < _CARAVAN, 5.0 + 2.5 * w, 2.2 + 1.2 * w))
    lorry = (sub >= _LORRY) & moving
    truck = np.where(sub < _PICKUP, 5.1 + 0.8 * w, np.where(lorry, 10.0 + 3.5 * w, 4.0 + 4.0 * w) + 2.2)
    return np.choose(kind, [car, other, truck])


def drop_overlapping(xy: NDArray[np.float64], length_m: NDArray[np.float64], gap_m: float = 0.4) -> NDArray[np.bool_]:
    """(M,) keep-mask of vehicles in a row: the longest first, a shorter one is dropped where it would overlap.

    xy (M,2) footprint centres, length_m (M,) overall lengths; two overlap when their centres are closer than
    half their summed lengths plus ``gap_m``.
    """
    keep = np.zeros(xy.shape[0], dtype=bool)
    for i in np.argsort(-length_m, kind="stable"):
        k = np.flatnonzero(keep)
        d = np.linalg.norm(xy[k] - xy[i], axis=1)
        keep[i] = not np.any(d < 0.5 * (length_m[k] + length_m[i]) + gap_m)
    return keep


def vehicles(xy: NDArray[np.float64], z: NDArray[np.float64], yaw: NDArray[np.float64], u: NDArray[np.float64],
             ids: NDArray[np.uint16], moving: bool, refl_jit: NDArray[np.float64]) -> MeshBatch:
    """M vehicles as boxes, kind by ``u[:, 4]`` (``VEHICLE_KIND_EDGES``), sub-kind by ``u[:, 5]``.

    Labels follow SemanticKITTI: car = cars and vans with one continuous body; other-vehicle = buses, caravans
    and trailers; truck = pickups, box trucks and lorries (cabin separate from the cargo body). xy (M,2) is the
    centre of the footprint, z (M,) the ground under it, yaw (M,) rad, u (M,8) uniform draws; lengths from
    ``vehicle_lengths_m``.
    """
    m = xy.shape[0]
    if m == 0:
        return MeshBatch.empty()
    kind, sub = vehicle_kinds(u), u[:, 5]
    L = vehicle_lengths_m(u, moving)
    fwd = np.c_[np.cos(yaw), np.sin(yaw)]
    sem_car, sem_van, sem_truck = (MOVING_CAR, MOVING_OTHER_VEHICLE, MOVING_TRUCK) if moving else (CAR, OTHER_VEHICLE, TRUCK)
    paint = 0.6 + 0.8 * u[:, 2]  # dark to bright paint of vans, buses and trucks
    r_car = REFLECTIVITY[CAR] * (0.4 + 1.6 * u[:, 2]) * refl_jit  # dark to bright paint
    parts = []
    c = (kind == 0) & (sub >= _VAN)
    if np.any(c):
        W = 1.7 + 0.2 * u[c, 1]
        parts.append(boxes(np.c_[xy[c], z[c] + 0.3], np.c_[L[c], W, np.full(c.sum(), 0.65)], yaw[c], sem_car, ids[c],
                           r_car[c]))
        cab = np.c_[xy[c] - fwd[c] * (0.12 * L[c])[:, None], z[c] + 0.95]
        # the cabin is mostly glass: negative reflectivity marks surfaces that return only sometimes
        parts.append(boxes(cab, np.c_[0.52 * L[c], 0.92 * W, 0.45 + 0.12 * u[c, 3]], yaw[c], sem_car, ids[c],
                           -0.6 * r_car[c]))
    c = (kind == 0) & (sub < _VAN)  # one-body vans (SemanticKITTI: car)
    if np.any(c):
        parts.append(boxes(np.c_[xy[c], z[c] + 0.3], np.c_[L[c], np.full(c.sum(), 1.95), 1.6 + 0.5 * u[c, 3]], yaw[c],
                           sem_car, ids[c], r_car[c]))
    v = kind == 1
    if np.any(v):
        bus, caravan = sub[v] < _BUS, (sub[v] >= _BUS) & (sub[v] < _CARAVAN)
        W = np.where(bus, 2.5, np.where(caravan, 2.2 + 0.2 * u[v, 1], 1.4 + 0.5 * u[v, 1]))
        H = np.where(bus, 3.0, np.where(caravan, 2.3 + 0.4 * u[v, 3], 0.35 + 0.55 * u[v, 3]))  # trailers: low
        clearance = np.where(bus, 0.3, np.where(caravan, 0.35, 0.4))
        parts.append(boxes(np.c_[xy[v], z[v] + clearance], np.c_[L[v], W, H], yaw[v], sem_van, ids[v],
                           REFLECTIVITY[OTHER_VEHICLE] * paint[v] * refl_jit[v]))
    r_t = REFLECTIVITY[TRUCK] * paint * refl_jit
    p = (kind == 2) & (sub < _PICKUP)  # pickups: cabin in front, an open bed behind
    if np.any(p):
        cab_l, bed_l = 0.55 * L[p], 0.42 * L[p]
        parts.append(boxes(np.c_[xy[p] + fwd[p] * (0.5 * (L[p] - cab_l))[:, None], z[p] + 0.4],
                           np.c_[cab_l, np.full(p.sum(), 1.9), 1.35 + 0.15 * u[p, 3]], yaw[p], sem_truck, ids[p], r_t[p]))
        parts.append(boxes(np.c_[xy[p] - fwd[p] * (0.5 * (L[p] - bed_l))[:, None], z[p] + 0.45],
                           np.c_[bed_l, np.full(p.sum(), 1.9), np.full(p.sum(), 0.55)], yaw[p], sem_truck, ids[p], r_t[p]))
    b = (kind == 2) & (sub >= _PICKUP)  # box trucks and lorries: a cab and a separate cargo body 0.2 m behind it
    if np.any(b):
        cab_l = 2.0
        body_l = L[b] - cab_l - 0.2
        H = np.where(body_l > 9.0, 2.7 + 0.3 * u[b, 3], 2.3 + 0.5 * u[b, 3])
        body_c = xy[b] - fwd[b] * (0.5 * (L[b] - body_l))[:, None]
        parts.append(boxes(np.c_[body_c, z[b] + 1.0], np.c_[body_l, np.full(b.sum(), 2.5), H], yaw[b], sem_truck, ids[b],
                           r_t[b]))
        cab_c = xy[b] + fwd[b] * (0.5 * (L[b] - cab_l))[:, None]
        parts.append(boxes(np.c_[cab_c, z[b] + 0.45], np.c_[np.full(b.sum(), cab_l), np.full(b.sum(), 2.4),
                                                            2.3 + 0.4 * u[b, 1]], yaw[b], sem_truck, ids[b], r_t[b]))
    return MeshBatch.concat(parts)


def people(xy: NDArray[np.float64], z: NDArray[np.float64], u: NDArray[np.float64], ids: NDArray[np.uint16],
           moving: bool) -> MeshBatch:
    """Pedestrians: legs, torso and head as cylinders (1.55-1.95 m tall)."""
    m = xy.shape[0]
    if m == 0:
        return MeshBatch.empty()
    sem = MOVING_PERSON if moving else PERSON
    h = 1.55 + 0.4 * u[:, 0]
    r = REFLECTIVITY[PERSON] * (0.7 + 0.6 * u[:, 1])
    legs = cylinders(np.c_[xy, z], np.full(m, 0.17), 0.47 * h, sem, ids, r)
    torso = cylinders(np.c_[xy, z + 0.47 * h], np.full(m, 0.21 + 0.05 * u[:, 2]), 0.38 * h, sem, ids, r)
    head = cylinders(np.c_[xy, z + 0.85 * h], np.full(m, 0.1), 0.15 * h, sem, ids, r)
    return MeshBatch.concat([legs, torso, head])
