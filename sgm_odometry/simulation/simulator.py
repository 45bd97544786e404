"""The LiDAR simulator: a route, a lazily generated world and the HDL-64E model -> labelled scans.

Frame ``i`` is a pure function of (route, seed, settings, i): the world is deterministic per seed and the
sensor noise of frame ``i`` is drawn from ``default_rng([seed, 7, i])``, so frames can be generated in any
order (random access for datasets, regeneration on demand for training) and come out identical.

Memory: only the tiles near recent frames (LRU, ``tile_cache``) and the ray-casting scenes of the last few
tile neighbourhoods are held; a 4541-frame KITTI-00 route never holds more than that.
"""

from __future__ import annotations

import functools
import logging
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.simulation.facades import window_extra_range, window_mask
from sgm_odometry.simulation.fences import picket_returns
from sgm_odometry.simulation.intensity_texture import (
    DARK_PATCH_COHERENCE, DARK_RUN_STEP_CORR, SMOOTH_READING_NOISE, clustered_uniform, intensity_gain,
    laser_drift_gain, laser_run_normal,
)
from sgm_odometry.simulation.meshes import GROUND, MeshBatch
from sgm_odometry.simulation.routes import FRAME_DT_S, Route
from sgm_odometry.simulation.sensor import (
    GLASS_RETURN_PROB,
    FOLIAGE_RUN_STEP_CORR,
    MESH_FENCE_RETURN_PROB,
    HDL64E,
    detection_mask,
    foliage_depth,
    foliage_depth_from_normal,
    intensity_from_reflectivity,
    jitter_directions,
    ray_grid,
    received_power,
)
from sgm_odometry.simulation.world import (
    BUILDING,
    DARK_RETURN_PROB,
    FENCE,
    GROUND_CLASSES,
    REFLECTIVITY,
    TERRAIN,
    VEGETATION,
    World,
    build_road_network,
    class_lut,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimSettings:
    """Simulator tunables (mirrors ``SimulationConfig`` in sgm_odometry.config)."""

    tile_size_m: float = 40.0
    neighbourhood_tiles: int = 2
    tile_cache: int = 96
    scene_cache: int = 3
    label_max_range_m: float = 50.0
    stuff_instance_ids: bool = True
    moving_objects: bool = True
    range_noise_sigma_m: float = 0.007
    ring_range_bias_sigma_m: float = 0.035
    dropout_prob: float = 0.005
    detection_range_m: float = 62.0
    foliage_depth_m: float = 0.14
    grass_depth_m: float = 0.015
    mesh_depth_m: float = 0.03
    facade_windows: bool = True
    lane_offset_m: float = 1.6
    dark_returns: bool = True
    intensity_texture: bool = True
    intensity_floor_power: float = 0.2
    ring_intensity_gain_sigma: float = 0.08
    smooth_intensity_texture: bool = True
    weak_laser_share: float = 0.08
    laser_intensity_drift_sigma: float = 0.15
    dark_return_patches: bool = True
    dark_return_runs: float = 0.2
    guard_rails: bool = True
    kerb_variety: bool = True
    lumpy_hedges: bool = True
    front_gardens: bool = True
    picket_fences: bool = True
    foliage_run_share: float = 0.85
    ray_threads: int = 0

    @staticmethod
    def from_config(cfg) -> "SimSettings":  # type: ignore[no-untyped-def]
        """From a ``SimulationConfig`` (pydantic) or None (defaults)."""
        if cfg is None:
            return SimSettings()
        return SimSettings(**{k: getattr(cfg, k) for k in SimSettings.__dataclass_fields__ if hasattr(cfg, k)})


@dataclass(frozen=True)
class SimFrame:
    """One simulated scan in storage order (ring by ring).

    Attributes:
        points: (N, 4) float32 x, y, z [m] in the LiDAR frame, intensity [0, 1].
        semantic_raw: (N,) uint16 SemanticKITTI raw ids (0 = unlabeled, beyond label_max_range_m).
        instance_id: (N,) uint16 instance ids (0 = none).
        ring: (N,) int16 beam index (0 = top).
        T_world_lidar: (4, 4) pose of the scan.
    """

    frame_index: int
    points: NDArray[np.float32]
    semantic_raw: NDArray[np.uint16]
    instance_id: NDArray[np.uint16]
    ring: NDArray[np.int16]
    T_world_lidar: NDArray[np.float64]

    @property
    def labels(self) -> NDArray[np.uint32]:
        """(N,) uint32 SemanticKITTI labels (instance << 16 | semantic)."""
        return (self.instance_id.astype(np.uint32) << 16) | self.semantic_raw.astype(np.uint32)


class _Scene:
    """A RaycastingScene over the static tiles of one neighbourhood, with per-triangle attributes."""

    def __init__(self, world: World, cix: int, ciy: int, radius: int) -> None:
        import open3d as o3d

        tiles = [world.tile(cix + dx, ciy + dy) for dy in range(-radius, radius + 1) for dx in range(-radius, radius + 1)]
        mesh = MeshBatch.concat([t.mesh for t in tiles])
        self.semantic = mesh.semantic
        self.instance = mesh.instance
        self.reflectivity = mesh.reflectivity
        self.n_triangles = mesh.n_triangles
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(mesh.vertices, dtype=np.float32)),
            o3d.core.Tensor(np.ascontiguousarray(mesh.triangles, dtype=np.uint32)),
        )
        n = tiles[0].raster.shape[0]
        side = 2 * radius + 1
        raster = np.zeros((side * n, side * n), dtype=np.uint8)
        for t in tiles:
            r0, c0 = (t.iy - (ciy - radius)) * n, (t.ix - (cix - radius)) * n
            raster[r0:r0 + n, c0:c0 + n] = t.raster
        self.raster = raster
        self.raster_origin = np.array([(cix - radius) * world.tile_size_m, (ciy - radius) * world.tile_size_m])
        self.raster_res_m = world.raster_res_m

    def ground_class(self, xy: NDArray[np.float64]) -> NDArray[np.uint16]:
        ij = np.floor((xy - self.raster_origin) / self.raster_res_m).astype(np.int64)
        n = self.raster.shape[0]
        ij = np.clip(ij, 0, n - 1)
        return GROUND_CLASSES[self.raster[ij[:, 1], ij[:, 0]]]


class LidarSimulator:
    """Labelled HDL-64E scans along a route through a procedural world.

    Args:
        route: the drive (10 Hz LiDAR poses + calibration).
        seed: world and noise seed.
        settings: simulator tunables (defaults: :class:`SimSettings`).
        sensor: the sensor model (default: HDL-64E as in KITTI).
    """

    def __init__(self, route: Route, seed: int = 0, settings: SimSettings | None = None, sensor: HDL64E | None = None) -> None:
        self.route = route
        self.seed = int(seed)
        self.settings = settings or SimSettings()
        s = self.settings
        self.sensor = sensor or HDL64E(range_noise_sigma_m=s.range_noise_sigma_m, dropout_prob=s.dropout_prob,
                                       detection_range_m=s.detection_range_m)
        #: (n_rings,) range offset of each laser [m]: fixed for a simulator seed (one sensor per world), Gaussian
        #: with sigma ``ring_range_bias_sigma_m`` (zeros when it is 0)
        self.ring_range_bias_m = (np.random.default_rng([self.seed, 11]).standard_normal(self.sensor.n_rings)
                                  .astype(np.float32) * np.float32(s.ring_range_bias_sigma_m))
        # each laser's own intensity calibration: a log-normal gain per ring, fixed per world seed
        self.ring_intensity_gain = np.exp(np.random.default_rng([self.seed, 12]).standard_normal(self.sensor.n_rings)
                                          * s.ring_intensity_gain_sigma).astype(np.float32)
        if s.weak_laser_share > 0:  # a few weak channels read 0.3-0.6 of the others (real HDL-64E: ~5 of 64 rows)
            wrng = np.random.default_rng([self.seed, 13])
            weak = wrng.random(self.sensor.n_rings) < s.weak_laser_share
            self.ring_intensity_gain[weak] *= wrng.uniform(0.3, 0.6, int(weak.sum())).astype(np.float32)
        self._road = None
        self._world: World | None = None
        self._scenes: OrderedDict[tuple[int, int], _Scene] = OrderedDict()
        self._rays: tuple[NDArray[np.float32], NDArray[np.bool_], NDArray[np.int16]] | None = None
        self._route_s: NDArray[np.float64] | None = None

    def __len__(self) -> int:
        return len(self.route)

    @property
    def world(self) -> World:
        """The world (built on first use: the road network needs all route poses)."""
        if self._world is None:
            s = self.settings
            road = build_road_network(self.route.T_world_lidar, self.seed, self.sensor.mount_height_m,
                                      lane_offset_m=s.lane_offset_m, guard_rails=s.guard_rails,
                                      kerb_variety=s.kerb_variety)
            self._world = World(road, self.seed, tile_size_m=s.tile_size_m, tile_cache=s.tile_cache,
                                stuff_instance_ids=s.stuff_instance_ids, moving_objects=s.moving_objects,
                                lumpy_hedges=s.lumpy_hedges, front_gardens=s.front_gardens,
                                picket_fences=s.picket_fences)
            p = self.route.T_world_lidar[:, :2, 3]
            self._route_s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
        return self._world

    def _scene(self, xy: NDArray[np.float64]) -> _Scene:
        world = self.world
        key = world.tile_index(xy)
        sc = self._scenes.get(key)
        if sc is None:
            sc = _Scene(world, key[0], key[1], self.settings.neighbourhood_tiles)
            self._scenes[key] = sc
            while len(self._scenes) > self.settings.scene_cache:
                self._scenes.popitem(last=False)
            log.debug("scene for tile %s: %d triangles", key, sc.n_triangles)
        else:
            self._scenes.move_to_end(key)
        return sc

    def _moving_columns(self, moving: MeshBatch, T_world_lidar: NDArray[np.float64]) -> NDArray[np.bool_]:
        """(n_columns,) bool: azimuth columns that can see any moving-object vertex (objects span < 180 deg)."""
        n_col = self.sensor.n_columns
        v = (moving.vertices.astype(np.float64) - T_world_lidar[:3, 3]) @ T_world_lidar[:3, :3]
        az = np.arctan2(v[:, 1], v[:, 0])
        col = np.floor(np.mod(az, 2 * np.pi) / (2 * np.pi) * n_col).astype(np.int64)
        # group vertices per object (8-42 vertices per primitive, objects are contiguous): use instance ids
        tri_inst = moving.instance
        vert_inst = np.zeros(v.shape[0], dtype=np.int64)
        vert_inst[moving.triangles.ravel()] = np.repeat(tri_inst, 3)
        mask = np.zeros(n_col, dtype=bool)
        for k in np.unique(vert_inst):
            c = col[vert_inst == k]
            a = az[vert_inst == k]
            lo, hi = (c.min(), c.max()) if np.ptp(a) < np.pi else (None, None)
            if lo is None:  # wraps across +-180 deg
                cc = np.mod(c + n_col // 2, n_col)
                lo, hi = cc.min() - n_col // 2, cc.max() - n_col // 2
            idx = np.arange(lo - 2, hi + 3) % n_col
            mask[idx] = True
        return mask

    def simulate(self, frame_index: int) -> SimFrame:
        """Ray-cast frame ``frame_index`` of the route: points in the LiDAR frame with labels, ring order."""
        import open3d as o3d

        i = int(frame_index)
        if not 0 <= i < len(self.route):
            from sgm_odometry.errors import SimulationError

            raise SimulationError(f"frame {i} is outside the route {self.route.name!r} (0..{len(self.route) - 1})")
        T = self.route.T_world_lidar[i]
        scene = self._scene(T[:2, 3])
        assert self._route_s is not None
        if self._rays is None:
            d_all, blocked, ring_all = ray_grid(self.sensor)
            active = np.flatnonzero(~blocked)  # rays that can leave the ego vehicle, storage order
            self._rays = (d_all[active], ring_all[active], (active % self.sensor.n_columns).astype(np.int64))
        dirs0, ring, column = self._rays
        rng = np.random.default_rng([self.seed, 7, i])
        dirs = jitter_directions(dirs0, self.sensor.beam_jitter_deg, rng)
        R = T[:3, :3].astype(np.float32)
        rays = np.empty((dirs.shape[0], 6), dtype=np.float32)
        rays[:, :3] = T[:3, 3].astype(np.float32)
        # rotate without BLAS (its worker threads would compete with the ray caster's)
        rays[:, 3:] = dirs[:, 0:1] * R[:, 0] + dirs[:, 1:2] * R[:, 1] + dirs[:, 2:3] * R[:, 2]
        dw = rays[:, 3:]
        nthreads = self.settings.ray_threads
        hit = scene.scene.cast_rays(o3d.core.Tensor(rays), nthreads=nthreads)
        t_hit = hit["t_hit"].numpy()
        prim = hit["primitive_ids"].numpy()
        normals = hit["primitive_normals"].numpy()
        # moving objects: a small second scene, nearest hit wins; only the columns whose azimuth can meet
        # a moving object are cast (a tiny BVH still costs per ray)
        moving = self.world.moving_mesh(i * FRAME_DT_S, float(self._route_s[i]), T[:2, 3])
        mov_rays = mov_prim = None
        if moving.n_triangles:
            sub = np.flatnonzero(self._moving_columns(moving, T)[column])
            dyn = o3d.t.geometry.RaycastingScene()
            dyn.add_triangles(o3d.core.Tensor(moving.vertices), o3d.core.Tensor(moving.triangles.astype(np.uint32)))
            hd = dyn.cast_rays(o3d.core.Tensor(rays[sub]), nthreads=nthreads)
            t2 = hd["t_hit"].numpy()
            c = t2 < t_hit[sub]  # inf (no hit) never wins
            if np.any(c):
                mov_rays = sub[c]
                mov_prim = hd["primitive_ids"].numpy()[c].astype(np.int64)
                t_hit[mov_rays] = t2[c]
                normals[mov_rays] = hd["primitive_normals"].numpy()[c]
        idx = np.flatnonzero(np.isfinite(t_hit))
        pv = prim[idx].astype(np.int64)
        if mov_rays is not None:
            is_mov = np.zeros(t_hit.shape[0], dtype=bool)
            is_mov[mov_rays] = True
            pos_mov = np.flatnonzero(is_mov[idx])
            pv[pos_mov] = 0  # placeholder, overwritten below
        sem_v = scene.semantic[pv]
        inst_v = scene.instance[pv]
        refl_v = scene.reflectivity[pv]
        if mov_rays is not None:
            order = np.argsort(mov_rays)  # idx is increasing, so are mov_rays after sorting
            mp = mov_prim[order]
            sem_v[pos_mov], inst_v[pos_mov], refl_v[pos_mov] = moving.semantic[mp], moving.instance[mp], moving.reflectivity[mp]
        t = t_hit[idx]
        nv = normals[idx]
        glass_v = refl_v < 0
        t, sem_v, inst_v, refl_v, nv = self._through_glass(scene, rays, idx, t, sem_v, inst_v, refl_v, nv, rng)
        mesh_v = glass_v & (sem_v == FENCE)  # returns from a mesh fence (not from what lies behind it)
        dv = dw[idx]
        cos_inc = np.abs(nv[:, 0] * dv[:, 0] + nv[:, 1] * dv[:, 1] + nv[:, 2] * dv[:, 2])
        if self.settings.facade_windows:  # recessed windows: lost returns, or returns from the rooms behind
            b = np.flatnonzero(sem_v == BUILDING)
            if b.size:
                pw = rays[:1, :3].astype(np.float64) + dv[b].astype(np.float64) * t[b, None]  # one origin
                on, depth = window_mask(pw, nv[b], inst_v[b], self.seed)
                t[b] += window_extra_range(on, depth, cos_inc[b], rng)
        ok = np.isfinite(t)
        if not np.all(ok):
            idx, t, sem_v, inst_v, refl_v, cos_inc, mesh_v = (
                a[ok] for a in (idx, t, sem_v, inst_v, refl_v, cos_inc, mesh_v))
        d_loc = dirs[idx]
        g = sem_v == GROUND
        if np.any(g):
            pw = T[:3, 3][None, :2] + dw[idx[g], :2].astype(np.float64) * t[g, None]
            gc = scene.ground_class(pw)
            sem_v[g] = gc
            refl_v[g] = _refl_lut()[gc]
        keep = detection_mask(t, refl_v, cos_inc, self.sensor, rng)
        idx, t, d_loc, cos_inc, sem_v, inst_v, refl_v, mesh_v = (
            a[keep] for a in (idx, t, d_loc, cos_inc, sem_v, inst_v, refl_v, mesh_v))
        if self.settings.mesh_depth_m > 0:  # wires, bars and posts at their own depths, not one flat face
            mesh = np.flatnonzero(mesh_v)
            t[mesh] += foliage_depth(mesh.size, self.settings.mesh_depth_m, rng)
        if self.settings.foliage_depth_m > 0:  # leaf volumes return from inside, not from a surface
            veg = np.flatnonzero(sem_v == VEGETATION)
            share = self.settings.foliage_run_share
            if share > 0 and veg.size:  # part of the depth follows the laser's sweep: smooth along a ring
                run = laser_run_normal(ring[idx[veg]], column[idx[veg]], self.sensor.n_rings, self.sensor.n_columns,
                                       FOLIAGE_RUN_STEP_CORR, rng)
                z = np.sqrt(1.0 - share) * rng.standard_normal(veg.size) + np.sqrt(share) * run
                t[veg] += foliage_depth_from_normal(z, self.settings.foliage_depth_m)
            else:
                t[veg] += foliage_depth(veg.size, self.settings.foliage_depth_m, rng)
        if self.settings.grass_depth_m > 0:  # grass blades end at random heights below the top: a depth normal to the ground
            grass = np.flatnonzero(sem_v == TERRAIN)
            t[grass] += foliage_depth(grass.size, self.settings.grass_depth_m, rng) / np.maximum(cos_inc[grass], 0.1)
        r = t + rng.standard_normal(t.shape[0], dtype=np.float32) * np.float32(self.sensor.range_noise_sigma_m)
        if self.settings.ring_range_bias_sigma_m > 0:  # each laser's own range offset (calibration error)
            r = r + self.ring_range_bias_m[ring[idx]]
        xyz = d_loc * r[:, None]
        lambert = received_power(t, refl_v, cos_inc, self.sensor, incidence_exponent=1.0, min_cos=0.0)
        st = self.settings
        smooth, patches = st.smooth_intensity_texture, st.dark_return_patches
        refl_i = refl_v
        if st.intensity_texture or patches:  # hits in the world frame: the textures are fixed there
            pw = T[:3, 3][None, :] + dw[idx].astype(np.float64) * r[:, None].astype(np.float64)
        if st.intensity_texture:  # texture and speckle: real intensity bands are wide
            refl_i = refl_v * intensity_gain(sem_v, pw, self.seed, rng, smooth=smooth)  # the sign still marks glass
        ring_gain = self.ring_intensity_gain[ring[idx]]
        if st.laser_intensity_drift_sigma > 0:  # each laser's gain drifts over the sweep
            ring_gain = ring_gain * laser_drift_gain(ring[idx], column[idx] * (360.0 / self.sensor.n_columns),
                                                     self.sensor.n_rings, st.laser_intensity_drift_sigma, rng)
        if smooth:  # the laser's gain acts on the received power, before the reading is quantised
            refl_i, lambert = refl_i * ring_gain, lambert * ring_gain
        dark_u = floor_u = None
        if patches or st.dark_return_runs > 0:  # dark returns in patches on a surface and / or runs along a laser
            run = (laser_run_normal(ring[idx], column[idx], self.sensor.n_rings, self.sensor.n_columns,
                                    DARK_RUN_STEP_CORR, rng) if st.dark_return_runs > 0 else None)
            coh = DARK_PATCH_COHERENCE if patches else 0.0
            dark_u, floor_u = (clustered_uniform(sem_v, pw if patches else None, self.seed, rng, coherence=coh,
                                                 layer=layer, laser_run=run, run_share=st.dark_return_runs)
                               for layer in (0, 1))
        inten = intensity_from_reflectivity(refl_i, cos_inc, rng,
                                            dark_prob=_dark_lut()[sem_v] if st.dark_returns else None,
                                            power=lambert, floor_power=st.intensity_floor_power,
                                            noise_sigma=SMOOTH_READING_NOISE if smooth else 0.05,
                                            dark_u=dark_u, floor_u=floor_u)
        if not smooth:  # session 14: the laser's gain scales the quantised reading (all gains 1 when they are off)
            inten = np.minimum(inten * ring_gain, np.float32(1.0))
        far = r > self.settings.label_max_range_m
        sem_v[far] = 0
        inst_v[far] = 0
        points = np.empty((idx.shape[0], 4), dtype=np.float32)
        points[:, :3] = xyz
        points[:, 3] = inten
        return SimFrame(i, points, sem_v, inst_v, ring[idx], T.copy())


    def _through_glass(self, scene: "_Scene", rays: NDArray[np.float32], idx: NDArray[np.int64], t: NDArray[np.float32],
                       sem: NDArray[np.uint16], inst: NDArray[np.uint16], refl: NDArray[np.float32],
                       nrm: NDArray[np.float32], rng: np.random.Generator, max_passes: int = 2):  # type: ignore[no-untyped-def]
        """Car windows and mesh fences (negative reflectivity): GLASS_RETURN_PROB (fences: MESH_FENCE_RETURN_PROB;
        slatted fences with ``picket_fences``: their slat pattern) of the hits return from the glass, the other
        rays pass through (both windows at most ``max_passes`` times) and hit what lies behind in the static
        scene, as real LiDAR rays do. Per-hit arrays (K,) / normals (K,3) for the rays ``idx`` (world rays
        (R,6)); returns them updated, with t = inf where a ray passed through into the open (no return) and
        the reflectivity of glass hits that return made positive (their detection draw is done here).
        """
        import open3d as o3d

        glass = refl < 0
        if not np.any(glass):
            return t, sem, inst, refl, nrm
        t, sem, inst, refl, nrm = t.copy(), sem.copy(), inst.copy(), refl.copy(), nrm.copy()
        k = np.flatnonzero(glass)
        for p in range(max_passes + 1):
            p_ret = np.where(sem[k] == FENCE, np.float32(MESH_FENCE_RETURN_PROB), np.float32(GLASS_RETURN_PROB))
            through = rng.random(k.size, dtype=np.float32) >= p_ret
            if self.settings.picket_fences:  # slatted fences: the slat pattern decides, not a draw
                f = np.flatnonzero(sem[k] == FENCE)
                if f.size:
                    kf = k[f]
                    hit = rays[idx[kf], :3].astype(np.float64) + rays[idx[kf], 3:].astype(np.float64) * t[kf, None]
                    picket, solid = picket_returns(hit, nrm[kf], inst[kf], self.seed)
                    through[f[picket]] = ~solid[picket]
            refl[k[~through]] = -refl[k[~through]]  # these return from the glass
            k = k[through]
            if k.size == 0:
                break
            if p == max_passes:
                t[k] = np.inf
                break
            r2 = rays[idx[k]].copy()
            r2[:, :3] += r2[:, 3:] * (t[k] + 0.05)[:, None]
            h2 = scene.scene.cast_rays(o3d.core.Tensor(r2), nthreads=self.settings.ray_threads)
            t2 = h2["t_hit"].numpy()
            hit = np.isfinite(t2)
            t[k[~hit]] = np.inf
            kh = k[hit]
            ph = h2["primitive_ids"].numpy()[hit].astype(np.int64)
            t[kh] = t[kh] + np.float32(0.05) + t2[hit]
            sem[kh], inst[kh], refl[kh] = scene.semantic[ph], scene.instance[ph], scene.reflectivity[ph]
            nrm[kh] = h2["primitive_normals"].numpy()[hit]
            k = kh[refl[kh] < 0]  # the far-side window of the same car
        return t, sem, inst, refl, nrm


@functools.cache
def _refl_lut() -> NDArray[np.float32]:
    """Reflectivity per raw semantic id (world.REFLECTIVITY; 0.3 for other ids)."""
    return class_lut(REFLECTIVITY, 0.3)


@functools.cache
def _dark_lut() -> NDArray[np.float32]:
    """Dark-return probability per raw semantic id (world.DARK_RETURN_PROB; 0 for other ids)."""
    return class_lut(DARK_RETURN_PROB, 0.0)
