"""Training data for the segmenter: labelled scans -> cached range images -> augmented crops.

Cache layout of one sequence (``DIR``): ``images.npy`` (F, 5, H, W) float16 projected channels (range, x, y, z,
intensity; 0 where empty), ``labels.npy`` (F, H, W) uint8 SemanticKITTI train ids of the shown points (0 =
unlabelled or empty), ``frames.npy`` (F,) int64 frame indices, and ``meta.json`` (source description, projection,
per-class pixel counts). A cache is rebuilt when its ``meta.json`` differs from what is asked for.

Augmentation works on the cached images (cheap, no re-projection): a random yaw is a column roll with the
x, y channels rotated by the same angle (exact up to the column quantisation), the y-flip mirrors the columns
and negates y, and point dropout blanks random pixels (the points behind them are not revealed, unlike a real
re-projection). Crops are random column windows of the rolled image.

Sim-to-real augmentations (all off by default): ``range_noise_m`` moves each point along its ray by Gaussian
noise (sigma uniform in [0, max] per crop), ``ring_bias_m`` adds one such offset per row (each laser ring's own
range bias, sigma uniform in [0, max]), ``ring_dropout`` blanks a fraction uniform in [0, max] of the
rows (whole laser rings, as dead or weak beams do), ``height_jitter_m`` shifts z by a uniform offset (sensor
height), ``pitch_jitter_deg`` / ``roll_jitter_deg`` rotate x, y, z about the y / x axis by a uniform angle
(mounting tilt); the geometric jitters change the coordinate channels only, not which pixel a point sits in
(below a degree that is about two rows). ``ring_intensity_gain`` multiplies each row's intensities by its own
log-normal gain (log sigma uniform in [0, max] per crop): each of a real HDL-64E's 64 lasers has its own intensity
calibration, and real KITTI scans show it as stripes (the median intensity of one class differs between adjacent
rows by 11-17 % in the log, the same pattern in every scan and sequence; 2-4 % in the simulator, where all lasers
read alike). ``intensity_field`` multiplies the intensities by a smooth random log-normal field (log sigma uniform
in [0, max], correlated over 4-48 columns along the rows and 1-4 rows across them): real intensities vary smoothly
along a ring inside one surface (adjacent pixels of a facade correlate by 0.72, of the road by 0.74), the
simulator's mostly per return (0.24 and 0.07), and a network trained on it reads a smooth intensity change as a
class boundary (shuffling the real building intensities among the building points raises real building IoU from
0.56 to 0.86). ``intensity_dropout`` replaces a crop's intensities by their median
with that probability (the network must also work without them). With ``intensity_reference`` the image's intensities are
histogram-matched first (:mod:`~sgm_odometry.segmentation.intensity`), exactly as at inference, and the
intensity scale / noise act on top of the matched values.

Object paste (:func:`paste_object`, in range-image space, after PolarMix's instance rotate-pasting): one connected
pixel region of a rare class is cut from a donor image, turned about z to a random azimuth (a column roll with x, y
rotated, as the random yaw) and written over the target where it is nearer than what the target shows there (or the
target pixel is empty): it hides what is behind it, and what is in front of it hides it. Its rows, so its elevation
and range, stay the donor's.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.datasets.synthetic import simulation_seed
from sgm_odometry.errors import DataError
from sgm_odometry.labelmap import semantic_kitti
from sgm_odometry.segmentation.intensity import normalise_image_intensity
from sgm_odometry.segmentation.projection import ProjectionParams, project, project_labels
from sgm_odometry.types import Scan

log = logging.getLogger(__name__)

N_TRAIN_CLASSES = 20  # SemanticKITTI train ids 0..19 (0 = unlabelled)


def select_frames(frame_indices: NDArray[np.int64], stride: int, offset: int = 0, max_frames: int | None = None) -> NDArray[np.int64]:
    """Every ``stride``-th frame starting at ``offset``, at most ``max_frames`` of them (evenly spread)."""
    sel = np.asarray(frame_indices, dtype=np.int64)[offset::max(1, int(stride))]
    if max_frames is not None and sel.shape[0] > max_frames:
        sel = sel[np.linspace(0, sel.shape[0] - 1, int(max_frames)).round().astype(np.int64)]
    return sel


@dataclass(frozen=True)
class CachedSequence:
    """Range images of one sequence (arrays may be read-only memory maps).

    Attributes:
        name: sequence name.
        images: (F, 5, H, W) float16.
        labels: (F, H, W) uint8 train ids.
        frames: (F,) int64 frame indices.
    """

    name: str
    images: NDArray[np.float16]
    labels: NDArray[np.uint8]
    frames: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.frames.shape[0])


def build_cache(scans: Iterable[Scan], n_frames: int, out_dir: Path, params: ProjectionParams, source: dict[str, Any],
                progress: Callable[[int], None] | None = None) -> CachedSequence:
    """Project ``n_frames`` labelled scans into ``out_dir`` (or reuse a matching cache there)."""
    out_dir = Path(out_dir)
    meta_path = out_dir / "meta.json"
    want = {"source": source, "projection": asdict(params), "frames": int(n_frames)}
    if meta_path.is_file():
        have = json.loads(meta_path.read_text())
        if {k: have.get(k) for k in want} == want:
            return load_cache(out_dir)
        log.info("%s: cache differs from the request, rebuilding", out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    meta_path.unlink(missing_ok=True)
    lut = semantic_kitti().learning_lut
    h, w = params.height, params.width
    imgs = np.lib.format.open_memmap(out_dir / "images.npy", mode="w+", dtype=np.float16, shape=(n_frames, 5, h, w))
    labs = np.lib.format.open_memmap(out_dir / "labels.npy", mode="w+", dtype=np.uint8, shape=(n_frames, h, w))
    frames = np.zeros(n_frames, dtype=np.int64)
    counts = np.zeros(N_TRAIN_CLASSES, dtype=np.int64)
    k = 0
    for scan in scans:
        if k >= n_frames:
            break
        if scan.semantic_raw is None:
            raise DataError(f"frame {scan.frame_index:06d} has no labels; segmenter training needs labelled scans")
        rimg = project(scan.points, params)
        train = lut[scan.semantic_raw.astype(np.int64)]
        lab = project_labels(train, rimg).astype(np.uint8)
        imgs[k] = rimg.image.astype(np.float16)
        labs[k] = lab
        frames[k] = scan.frame_index
        counts += np.bincount(lab[rimg.mask], minlength=N_TRAIN_CLASSES)[:N_TRAIN_CLASSES]
        k += 1
        if progress is not None:
            progress(1)
    if k != n_frames:
        raise DataError(f"{out_dir}: expected {n_frames} scans, got {k}")
    imgs.flush()
    labs.flush()
    del imgs, labs
    np.save(out_dir / "frames.npy", frames)
    want["pixel_counts"] = counts.tolist()
    meta_path.write_text(json.dumps(want, indent=1))
    return load_cache(out_dir)


def load_cache(out_dir: Path) -> CachedSequence:
    """Open a cache written by :func:`build_cache` (memory-mapped, read-only)."""
    out_dir = Path(out_dir)
    try:
        images = np.load(out_dir / "images.npy", mmap_mode="r")
        labels = np.load(out_dir / "labels.npy", mmap_mode="r")
        frames = np.load(out_dir / "frames.npy")
        name = str(json.loads((out_dir / "meta.json").read_text())["source"].get("sequence", out_dir.name))
    except (OSError, ValueError, KeyError) as err:
        raise DataError(f"{out_dir}: unreadable segmenter cache ({err}); delete the folder to rebuild it") from None
    return CachedSequence(name, images, labels, frames)


def pixel_counts(seqs: Iterable[CachedSequence]) -> NDArray[np.int64]:
    """(20,) labelled pixel count per train class over cached sequences."""
    out = np.zeros(N_TRAIN_CLASSES, dtype=np.int64)
    for s in seqs:
        out += np.bincount(np.asarray(s.labels).ravel(), minlength=N_TRAIN_CLASSES)[:N_TRAIN_CLASSES]
    return out


@dataclass(frozen=True)
class RareClassIndex:
    """Where the rare classes are, for crops centred on them (rare-class sampling, as DAFormer's RCS).

    Attributes:
        classes: (C,) train ids that can be drawn.
        probs: (C,) their draw probabilities (inverse square root of their pixel frequency, normalised).
        frames: per class, (K, 2) int64 rows (sequence index, frame index) of the frames holding it.
    """

    classes: NDArray[np.int64]
    probs: NDArray[np.float64]
    frames: tuple[NDArray[np.int64], ...]

    def draw(self, rng: np.random.Generator) -> tuple[int, int, int]:
        """A class, then a frame holding it: (train id, sequence index, frame index)."""
        j = int(rng.choice(self.classes.size, p=self.probs))
        si, fi = self.frames[j][int(rng.integers(self.frames[j].shape[0]))]
        return int(self.classes[j]), int(si), int(fi)


def rare_class_index(seqs: Sequence[CachedSequence], class_ids: Sequence[int], min_pixels: int = 20) -> RareClassIndex | None:
    """Index the frames of ``seqs`` that hold at least ``min_pixels`` pixels of each of ``class_ids``;
    None when no class is found anywhere."""
    per_frame = []
    for si, s in enumerate(seqs):
        for fi in range(len(s)):
            per_frame.append((si, fi, np.bincount(np.asarray(s.labels[fi]).ravel(), minlength=N_TRAIN_CLASSES)[:N_TRAIN_CLASSES]))
    if not per_frame:
        return None
    counts = np.stack([c for _, _, c in per_frame])  # (F, 20)
    where = np.array([(si, fi) for si, fi, _ in per_frame], dtype=np.int64)
    keep = [c for c in class_ids if 0 < c < N_TRAIN_CLASSES and np.any(counts[:, c] >= min_pixels)]
    if not keep:
        return None
    cls = np.asarray(keep, dtype=np.int64)
    freq = counts[:, cls].sum(0) / max(1, counts[:, 1:].sum())
    p = 1.0 / np.sqrt(np.maximum(freq, 1e-12))
    return RareClassIndex(cls, p / p.sum(), tuple(where[counts[:, c] >= min_pixels] for c in cls))


def _turn_xy_with_columns(channels: NDArray[np.float32], shift: int, width: int) -> None:
    """In place: rotate the x, y channels (1, 2) of ``channels`` (5, ...) about z by the angle of a roll right by
    ``shift`` of ``width`` columns (-2 pi shift / width: the azimuth decreases to the right)."""
    ang = -2.0 * np.pi * shift / width
    c, s = np.cos(ang), np.sin(ang)
    x, y = channels[1].copy(), channels[2].copy()
    channels[1] = c * x - s * y
    channels[2] = s * x + c * y


def paste_object(image: NDArray[np.float32], label: NDArray[np.int64], donor_image: NDArray[np.floating],
                 donor_label: NDArray[np.integer], class_id: int, rng: np.random.Generator, min_pixels: int = 20,
                 tries: int = 8) -> int:
    """In place: paste one connected region (8-neighbours) of ``class_id`` pixels of the donor into the target.

    Args:
        image: (5, H, W) float32 target image (range, x, y, z, intensity; 0 where empty), modified.
        label: (H, W) int64 target train ids, modified.
        donor_image: (5, H, W) donor image, same projection (its intensities normalised as the target's).
        donor_label: (H, W) donor train ids.
        class_id: the train id to cut out; a region of at least ``min_pixels`` pixels is drawn uniformly.
        rng: the draws (region, azimuth).
        tries: azimuths drawn; the first where at least half the region is in view is taken, else the one that
            shows most of it (in a street, most azimuths put a far object behind a wall).

    Returns:
        The number of pixels written (0 when the donor holds no such region or all of it stays hidden).
    """
    from scipy import ndimage

    regions, n = ndimage.label(np.asarray(donor_label) == class_id, structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        return 0
    sizes = np.bincount(regions.ravel(), minlength=n + 1)
    big = np.flatnonzero(sizes[1:] >= min_pixels) + 1
    if big.size == 0:
        return 0
    rows, cols = np.nonzero(regions == int(rng.choice(big)))
    px = np.asarray(donor_image[:, rows, cols], dtype=np.float32)  # (5, N)
    w = image.shape[-1]
    shifts = rng.integers(0, w, size=max(1, int(tries)))
    shown = image[0][rows[None, :], (cols[None, :] + shifts[:, None]) % w]  # (tries, N)
    in_view = (px[0] > 0) & ((shown <= 0) | (px[0] < shown))
    counts = in_view.sum(axis=1)
    ok = np.flatnonzero(2 * counts >= rows.size)
    k = int(ok[0]) if ok.size else int(np.argmax(counts))
    put = in_view[k]
    shift = int(shifts[k])
    _turn_xy_with_columns(px, shift, w)
    to_cols = (cols[put] + shift) % w
    image[:, rows[put], to_cols] = px[:, put]
    label[rows[put], to_cols] = class_id
    return int(put.sum())


@dataclass(frozen=True)
class AugmentSettings:
    """Augmentation of a training crop (see the module docstring)."""

    random_yaw: bool = True
    flip_y_prob: float = 0.5
    max_dropout: float = 0.1
    crop_width: int = 512
    intensity_scale: float = 0.0
    intensity_noise: float = 0.0
    range_noise_m: float = 0.0
    ring_bias_m: float = 0.0
    ring_dropout: float = 0.0
    height_jitter_m: float = 0.0
    pitch_jitter_deg: float = 0.0
    roll_jitter_deg: float = 0.0
    intensity_dropout: float = 0.0
    ring_intensity_gain: float = 0.0
    intensity_field: float = 0.0


def smooth_field(shape: tuple[int, int], rows_per_knot: int, cols_per_knot: int, rng: np.random.Generator) -> NDArray[np.float32]:
    """(H, W) float32 zero-mean, unit-variance-at-the-knots random field, bilinear between knots every
    ``rows_per_knot`` rows and ``cols_per_knot`` columns (wrapping around in the columns, like the azimuth)."""
    h, w = shape
    nr = h // rows_per_knot + 2
    nc = max(w // cols_per_knot, 1)
    knots = rng.standard_normal((nr, nc + 1)).astype(np.float32)
    knots[:, -1] = knots[:, 0]  # the azimuth wraps
    cpos = np.arange(w, dtype=np.float64) * nc / w
    c0 = np.floor(cpos).astype(np.int64)
    fc = (cpos - c0).astype(np.float32)
    along = knots[:, c0] * (1.0 - fc) + knots[:, c0 + 1] * fc  # (nr, W)
    rpos = np.arange(h, dtype=np.float64) / rows_per_knot
    r0 = np.floor(rpos).astype(np.int64)
    fr = (rpos - r0).astype(np.float32)[:, None]
    return (along[r0] * (1.0 - fr) + along[r0 + 1] * fr).astype(np.float32)


def _geometric_jitter(img: NDArray[np.float32], rng: np.random.Generator, aug: AugmentSettings) -> None:
    """In place: range noise along the rays, pitch / roll rotation and height offset of the x, y, z channels."""
    valid = img[0] > 0
    xyz = img[1:4]
    if aug.pitch_jitter_deg > 0 or aug.roll_jitter_deg > 0:
        p = np.deg2rad(rng.uniform(-aug.pitch_jitter_deg, aug.pitch_jitter_deg))
        r = np.deg2rad(rng.uniform(-aug.roll_jitter_deg, aug.roll_jitter_deg))
        cp, sp, cr, sr = np.cos(p), np.sin(p), np.cos(r), np.sin(r)
        rot = (np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
               @ np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])).astype(np.float32)
        xyz[:] = np.einsum("ij,jhw->ihw", rot, xyz)
    if aug.height_jitter_m > 0:
        xyz[2] += np.float32(rng.uniform(-aug.height_jitter_m, aug.height_jitter_m))
    if aug.range_noise_m > 0 or aug.ring_bias_m > 0:
        r0 = np.maximum(img[0], np.float32(1e-3))
        dr = np.zeros(r0.shape, dtype=np.float32)
        if aug.range_noise_m > 0:
            dr += rng.normal(0.0, rng.uniform(0.0, aug.range_noise_m), r0.shape).astype(np.float32)
        if aug.ring_bias_m > 0:  # one offset per row (laser ring)
            dr += rng.normal(0.0, rng.uniform(0.0, aug.ring_bias_m), (r0.shape[0], 1)).astype(np.float32)
        r1 = np.maximum(r0 + dr, np.float32(0.05))
        xyz *= r1 / r0
    img[0] = np.sqrt((xyz * xyz).sum(axis=0))
    img[:, ~valid] = 0.0


def augment(image: NDArray[np.floating], label: NDArray[np.integer], rng: np.random.Generator,
            aug: AugmentSettings, intensity_reference: NDArray[np.floating] | None = None,
            intensity_source: NDArray[np.floating] | None = None,
            centre_class: int | None = None) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
    """One augmented crop: image (5, H, W) -> (5, H, crop_width) float32, label (H, W) -> (H, crop_width) int64.

    ``centre_class``: the crop holds a random column of this train id (at a random place in the crop) where the
    augmented image still has it; otherwise, and by default, the crop is anywhere.

    ``intensity_reference`` (Q,): histogram-match the full image's intensities onto it first (mode quantile;
    with ``intensity_source``, the sequence's quantile function, mode quantile_running).
    """
    img = np.asarray(image, dtype=np.float32).copy()
    lab = np.asarray(label, dtype=np.int64).copy()
    if intensity_reference is not None:
        img = normalise_image_intensity(img, intensity_reference, source=intensity_source)
    w = img.shape[-1]
    if aug.flip_y_prob > 0 and rng.random() < aug.flip_y_prob:
        # y -> -y mirrors the azimuth: column c -> W - 1 - c (about the forward column)
        img = img[:, :, ::-1].copy()
        lab = lab[:, ::-1].copy()
        img[2] = -img[2]
    if aug.random_yaw:
        shift = int(rng.integers(0, w))
        img = np.roll(img, shift, axis=-1)
        lab = np.roll(lab, shift, axis=-1)
        _turn_xy_with_columns(img, shift, w)
    if aug.intensity_scale > 0 or aug.intensity_noise > 0:
        # the simulator's reflectance model is narrower than real KITTI's: scale the crop's intensities by a
        # factor uniform in [1 - s, 1 + s] and add per-pixel Gaussian noise (sigma uniform in [0, noise])
        valid = img[0] > 0
        inten = img[4] * np.float32(rng.uniform(1.0 - aug.intensity_scale, 1.0 + aug.intensity_scale))
        if aug.intensity_noise > 0:
            inten = inten + rng.normal(0.0, rng.uniform(0.0, aug.intensity_noise), inten.shape).astype(np.float32)
        img[4] = np.where(valid, np.clip(inten, 0.0, 1.0), 0.0)
    if aug.ring_intensity_gain > 0:  # each laser ring's own intensity calibration
        gain = np.exp(rng.normal(0.0, rng.uniform(0.0, aug.ring_intensity_gain), (img.shape[1], 1))).astype(np.float32)
        img[4] = np.clip(img[4] * gain, 0.0, 1.0)
    if aug.intensity_field > 0:  # smooth intensity variations inside surfaces, as along real rings
        field = smooth_field(img.shape[1:], int(rng.integers(1, 5)), int(rng.integers(4, 49)), rng)
        img[4] = np.clip(img[4] * np.exp(np.float32(rng.uniform(0.0, aug.intensity_field)) * field), 0.0, 1.0)
    if aug.intensity_dropout > 0 and rng.random() < aug.intensity_dropout:
        valid = img[0] > 0
        if valid.any():
            img[4][valid] = np.median(img[4][valid])
    if (aug.range_noise_m > 0 or aug.ring_bias_m > 0 or aug.height_jitter_m > 0 or aug.pitch_jitter_deg > 0
            or aug.roll_jitter_deg > 0):
        _geometric_jitter(img, rng, aug)
    if aug.ring_dropout > 0:
        rows = rng.random(img.shape[1]) < rng.uniform(0.0, aug.ring_dropout)
        img[:, rows] = 0.0
        lab[rows] = 0
    if aug.max_dropout > 0:
        p = rng.uniform(0.0, aug.max_dropout)
        drop = rng.random(lab.shape) < p
        img[:, drop] = 0.0
        lab[drop] = 0
    cw = min(int(aug.crop_width), w)
    if cw < w:
        cols = np.flatnonzero((lab == centre_class).any(axis=0)) if centre_class is not None else np.zeros(0, np.int64)
        if cols.size:
            c0 = int(np.clip(int(rng.choice(cols)) - int(rng.integers(cw // 8, cw - cw // 8)), 0, w - cw))
        else:
            c0 = int(rng.integers(0, w - cw + 1))
        img = img[:, :, c0:c0 + cw]
        lab = lab[:, c0:c0 + cw]
    return np.ascontiguousarray(img), np.ascontiguousarray(lab)


@dataclass(frozen=True)
class DataSource:
    """Where labelled scans come from: ``simulate`` along KITTI pose files, or a KITTI-layout ``kitti`` root."""

    kind: str
    poses_dir: Path | None = None
    root: Path | None = None


def open_sequence(source: DataSource, sequence: str, seed: int, simulation_config: Any = None) -> tuple[Any, dict[str, Any]]:
    """(Dataset, source description) of one sequence; raises DataError with what to pass."""
    if source.kind == "simulate":
        from sgm_odometry.datasets.synthetic import SyntheticDataset, simulator_code_hash

        if source.poses_dir is None:
            raise DataError("simulated segmenter training needs a folder of KITTI pose files (--poses-dir)")
        pf = Path(source.poses_dir) / f"{sequence}.txt"
        if not pf.is_file():
            raise DataError(f"{pf}: pose file not found; pass --poses-dir with KITTI poses/XX.txt files")
        sseed = simulation_seed(seed, sequence)
        ds = SyntheticDataset(poses_file=pf, seed=sseed, sequence=sequence, config=simulation_config)
        sim = simulation_config.model_dump(mode="json") if hasattr(simulation_config, "model_dump") else None
        desc = {"kind": "simulate", "sequence": sequence, "poses_sha": hashlib.sha256(pf.read_bytes()).hexdigest()[:16],
                "seed": sseed, "simulation": sim, "simulator_code": simulator_code_hash()}
        return ds, desc
    if source.kind == "kitti":
        from sgm_odometry.datasets.kitti import KittiDataset

        if source.root is None:
            raise DataError("KITTI-layout segmenter training needs --data ROOT")
        ds = KittiDataset(source.root, sequence, require_labels=True)
        return ds, {"kind": "kitti", "sequence": sequence, "root": str(Path(source.root).resolve())}
    raise DataError(f"unknown data kind {source.kind!r} (simulate or kitti)")



def cache_sequences(source: DataSource, sequences: Iterable[str], cache_root: Path, params: ProjectionParams, seed: int,
                    stride: int, max_frames: int | None = None, offset: int = 0, simulation_config: Any = None,
                    progress: Callable[[int], None] | None = None) -> list[CachedSequence]:
    """Cache (or reuse) every ``stride``-th frame of each sequence under ``cache_root/<kind>-<seq>-s<stride>...``."""
    out = []
    for seq in sequences:
        ds, desc = open_sequence(source, seq, seed, simulation_config)
        frames = select_frames(ds.frame_indices, stride, offset, max_frames)
        desc = dict(desc, stride=int(stride), offset=int(offset), max_frames=max_frames)
        tag = hashlib.sha256(json.dumps(desc, sort_keys=True).encode()).hexdigest()[:10]
        cdir = Path(cache_root) / f"{source.kind}-{seq}-{tag}"
        scans = (ds.scan(int(i)) for i in frames)
        out.append(build_cache(scans, int(frames.shape[0]), cdir, params, desc, progress))
    return out
