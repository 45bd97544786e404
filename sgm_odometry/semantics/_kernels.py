"""Compiled (numba) inner loops of instance extraction: cell keys, union-find, FPS steps, segment reductions.

Each kernel reproduces the numpy expression it replaces operation for operation (same float32/float64
arithmetic in the same order, no fastmath), so results are bit-identical; they only remove the temporary
arrays and the per-step numpy call overhead. Compiled on first use and cached next to this file
(``cache=True``); this module is imported lazily by the semantics functions that use it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_JIT = {"cache": True, "nogil": True, "boundscheck": False}


def set_num_threads(n: int) -> None:
    """Cap numba's thread pool at ``n`` (the kernels here are serial; this bounds any parallel use)."""
    import numba

    from sgm_odometry.numba_threads import choose_threading_layer

    choose_threading_layer()  # never the system's TBB (older than numba wants on Debian 12)
    numba.set_num_threads(max(1, min(int(n), numba.config.NUMBA_NUM_THREADS)))


@njit(**_JIT)
def cell_keys(
    xyz: np.ndarray, class_idx: np.ndarray, voxel_m: np.ndarray, axis_bits: int, axis_offset: int, max_index: int
) -> tuple[np.ndarray, np.ndarray, bool]:
    """(N,) int64 cell keys, (N,) bool validity and "all valid" of points (see ``clustering.voxel_keys``).

    ``floor(float32(x) / float32(size))`` per axis; a row with any |index| > max_index (or NaN) is invalid and
    gets index -axis_offset on every axis. Key: class << 3b | (ix + off) << 2b | (iy + off) << b | (iz + off).
    """
    n = xyz.shape[0]
    keys = np.empty(n, dtype=np.int64)
    valid = np.empty(n, dtype=np.bool_)
    all_valid = True
    lim = np.float32(max_index)
    for p in range(n):
        c = class_idx[p]
        s = voxel_m[c]
        vx = np.floor(np.float32(xyz[p, 0]) / s)
        vy = np.floor(np.float32(xyz[p, 1]) / s)
        vz = np.floor(np.float32(xyz[p, 2]) / s)
        ok = abs(vx) <= lim and abs(vy) <= lim and abs(vz) <= lim
        valid[p] = ok
        if ok:
            ix = np.int64(vx) + axis_offset
            iy = np.int64(vy) + axis_offset
            iz = np.int64(vz) + axis_offset
        else:
            all_valid = False
            ix = iy = iz = 0
        keys[p] = (np.int64(c) << (3 * axis_bits)) | (ix << (2 * axis_bits)) | (iy << axis_bits) | iz
    return keys, valid, all_valid


@njit(**_JIT)
def run_starts(keys: np.ndarray) -> np.ndarray:
    """(R,) int64 start index of each run of equal consecutive keys (keys non-empty)."""
    n = keys.shape[0]
    out = np.empty(n, dtype=np.int64)
    r = 0
    out[0] = 0
    r = 1
    for p in range(1, n):
        if keys[p] != keys[p - 1]:
            out[r] = p
            r += 1
    return out[:r]


@njit(**_JIT)
def expand_runs(inv_runs: np.ndarray, starts: np.ndarray, n: int) -> np.ndarray:
    """(n,) int64: ``np.repeat(inv_runs, run lengths)`` for runs starting at ``starts``."""
    out = np.empty(n, dtype=np.int64)
    r_count = starts.shape[0]
    for r in range(r_count):
        end = starts[r + 1] if r + 1 < r_count else n
        v = inv_runs[r]
        for p in range(starts[r], end):
            out[p] = v
    return out


@njit(**_JIT)
def _find(parent: np.ndarray, a: int) -> int:
    root = a
    while parent[root] != root:
        root = parent[root]
    while parent[a] != root:  # path compression
        nxt = parent[a]
        parent[a] = root
        a = nxt
    return root


@njit(**_JIT)
def components(n: int, pairs: np.ndarray) -> np.ndarray:
    """(n,) int64 connected-component labels of an undirected graph given as (E, 2) node pairs.

    Labels are numbered in the order of each component's smallest node (node 0's component is 0, the next
    node not in it starts component 1, ...): the numbering of ``scipy.sparse.csgraph.connected_components``.
    """
    parent = np.arange(n)
    for e in range(pairs.shape[0]):
        a = _find(parent, pairs[e, 0])
        b = _find(parent, pairs[e, 1])
        if a != b:
            if a < b:
                parent[b] = a
            else:
                parent[a] = b
    labels = np.empty(n, dtype=np.int64)
    root_label = np.full(n, -1, dtype=np.int64)
    count = 0
    for v in range(n):
        r = _find(parent, v)
        if root_label[r] < 0:
            root_label[r] = count
            count += 1
        labels[v] = root_label[r]
    return labels


@njit(**_JIT)
def counting_order(key: np.ndarray, n_keys: int, n_out: int) -> np.ndarray:
    """The first ``n_out`` entries of ``np.argsort(key, kind="stable")`` for keys in [0, n_keys)."""
    counts = np.zeros(n_keys + 1, dtype=np.int64)
    for p in range(key.shape[0]):
        counts[key[p] + 1] += 1
    for q in range(n_keys):
        counts[q + 1] += counts[q]
    out = np.empty(n_out, dtype=np.int64)
    for p in range(key.shape[0]):
        q = key[p]
        pos = counts[q]
        if pos < n_out:
            out[pos] = p
        counts[q] = pos + 1
    return out


@njit(**_JIT)
def _pairwise_leaf(buf: np.ndarray, lo: int, n: int, col: int) -> float:
    """numpy's ``pairwise_sum`` for n <= 128 items of ``buf[lo:lo+n, col]`` as float64."""
    if n < 8:
        res = -0.0
        for i in range(lo, lo + n):
            res += np.float64(buf[i, col])
        return res
    if n <= 128:
        r0 = np.float64(buf[lo, col])
        r1 = np.float64(buf[lo + 1, col])
        r2 = np.float64(buf[lo + 2, col])
        r3 = np.float64(buf[lo + 3, col])
        r4 = np.float64(buf[lo + 4, col])
        r5 = np.float64(buf[lo + 5, col])
        r6 = np.float64(buf[lo + 6, col])
        r7 = np.float64(buf[lo + 7, col])
        i = lo + 8
        stop = lo + n - (n % 8)
        while i < stop:
            r0 += np.float64(buf[i, col])
            r1 += np.float64(buf[i + 1, col])
            r2 += np.float64(buf[i + 2, col])
            r3 += np.float64(buf[i + 3, col])
            r4 += np.float64(buf[i + 4, col])
            r5 += np.float64(buf[i + 5, col])
            r6 += np.float64(buf[i + 6, col])
            r7 += np.float64(buf[i + 7, col])
            i += 8
        res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while i < lo + n:
            res += np.float64(buf[i, col])
            i += 1
        return res
    return 0.0  # not reached: callers pass n <= 128


@njit(**_JIT)
def _pairwise_sum(buf: np.ndarray, lo: int, n: int, col: int) -> float:
    """float64 sum of ``buf[lo:lo+n, col]`` in numpy's pairwise order (``pairwise_sum`` of the add loop:
    sequential below 8 items, 8 interleaved accumulators up to 128, halves split at a multiple of 8 above:
    sum(left) + sum(right)). Written with an explicit stack: numba's cache mishandles recursive functions."""
    if n <= 128:
        return _pairwise_leaf(buf, lo, n, col)
    s_lo = np.empty(64, dtype=np.int64)
    s_n = np.empty(64, dtype=np.int64)
    s_state = np.zeros(64, dtype=np.int64)  # 0: new, 1: left pending, 2: right pending
    s_left = np.empty(64, dtype=np.float64)
    top = 0
    s_lo[0] = lo
    s_n[0] = n
    while True:
        cl = s_lo[top]
        cn = s_n[top]
        if cn > 128:
            n2 = cn // 2
            n2 -= n2 % 8
            s_state[top] = 1
            top += 1
            s_lo[top] = cl
            s_n[top] = n2
            s_state[top] = 0
            continue
        v = _pairwise_leaf(buf, cl, cn, col)
        top -= 1
        while True:
            if top < 0:
                return v
            if s_state[top] == 1:  # left half done: keep it, sum the right half next
                s_left[top] = v
                s_state[top] = 2
                n2 = s_n[top] // 2
                n2 -= n2 % 8
                top += 1
                s_lo[top] = s_lo[top - 1] + n2
                s_n[top] = s_n[top - 1] - n2
                s_state[top] = 0
                break
            v = s_left[top] + v  # right half done
            top -= 1


@njit(**_JIT)
def segment_stats(
    pts: np.ndarray, rows: np.ndarray, starts: np.ndarray, counts: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per segment i (points ``pts[rows[starts[i]:starts[i]+counts[i]], :3]``): float64 sums, float32 minima
    and maxima, as (M, 3) arrays. The sums equal ``np.add.reduceat(points, starts, axis=0, dtype=float64)``
    bit for bit: the first point plus the pairwise sum of the others (numpy's reduceat inner loop)."""
    m = starts.shape[0]
    sums = np.empty((m, 3), dtype=np.float64)
    mins = np.empty((m, 3), dtype=np.float32)
    maxs = np.empty((m, 3), dtype=np.float32)
    width = 1
    for i in range(m):
        width = max(width, counts[i])
    buf = np.empty((width, 3), dtype=np.float32)
    for i in range(m):
        s = starts[i]
        c = counts[i]
        mnx = mxx = pts[rows[s], 0]
        mny = mxy = pts[rows[s], 1]
        mnz = mxz = pts[rows[s], 2]
        for r in range(c):
            row = rows[s + r]
            x = pts[row, 0]
            y = pts[row, 1]
            z = pts[row, 2]
            buf[r, 0] = x
            buf[r, 1] = y
            buf[r, 2] = z
            mnx = min(mnx, x)
            mxx = max(mxx, x)
            mny = min(mny, y)
            mxy = max(mxy, y)
            mnz = min(mnz, z)
            mxz = max(mxz, z)
        mins[i, 0] = mnx
        mins[i, 1] = mny
        mins[i, 2] = mnz
        maxs[i, 0] = mxx
        maxs[i, 1] = mxy
        maxs[i, 2] = mxz
        for a in range(3):
            total = np.float64(buf[0, a])
            if c > 1:
                total += _pairwise_sum(buf, 1, c - 1, a)
            sums[i, a] = total
    return sums, mins, maxs


@njit(**_JIT)
def fps_steps(c3: np.ndarray, n_cand: np.ndarray, sel: np.ndarray) -> None:
    """Farthest point sampling steps 1..k-1 on candidates ``c3`` (3, B, W) float32, in place into ``sel`` (B, k).

    ``sel[:, 0]`` holds the start candidate. Only the first ``n_cand[b]`` candidates of segment b are real;
    padding (repeats of candidate 0) could never be the first maximum, so it is skipped. Per step, like the
    numpy reference: d = ((x - lx)^2 + (y - ly)^2) + (z - lz)^2 in float32, mind = min(mind, d), the next
    point is the first argmax of mind. Candidates must be finite: mind is then >= +0 (or inf), and the int32
    bit patterns of non-negative floats order like the floats, so the maximum is taken as a (vectorised)
    integer maximum and its first occurrence is the argmax.
    """
    b_count, k = sel.shape
    mind = np.empty(c3.shape[2], dtype=np.float32)
    mind_bits = mind.view(np.int32)
    for b in range(b_count):
        n = n_cand[b]
        x = c3[0, b]
        y = c3[1, b]
        z = c3[2, b]
        for j in range(n):
            mind[j] = np.inf
        cur = sel[b, 0]
        for i in range(1, k):
            lx = x[cur]
            ly = y[cur]
            lz = z[cur]
            for j in range(n):
                dx = x[j] - lx
                dy = y[j] - ly
                dz = z[j] - lz
                d = dx * dx + dy * dy
                d = d + dz * dz
                mind[j] = min(mind[j], d)
            m = np.int32(-1)
            for j in range(n):
                m = max(m, mind_bits[j])
            arg = 0
            for j in range(n):
                if mind_bits[j] == m:
                    arg = j
                    break
            sel[b, i] = arg
            cur = arg


@njit(**_JIT)
def select_keys(
    pts4: np.ndarray,
    sem: np.ndarray,
    lut: np.ndarray,
    r2_max: np.float32,
    voxel_m: np.ndarray,
    axis_bits: int,
    axis_offset: int,
    max_index: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """Points of kept classes within range, with their cell keys, in one pass over the scan.

    Keeps point p when ``lut[sem[p]] >= 0`` and ``(x*x + y*y) + z*z <= r2_max`` in float32 (NaN/inf rows fail
    the test). Returns (K,) int64 kept rows, (K,) int64 class index, (K,) int64 cell keys and (K,) bool
    validity as :func:`cell_keys`, and whether all kept points are valid.
    """
    n = pts4.shape[0]
    kept = np.empty(n, dtype=np.int64)
    cls = np.empty(n, dtype=np.int64)
    keys = np.empty(n, dtype=np.int64)
    valid = np.empty(n, dtype=np.bool_)
    all_valid = True
    lim = np.float32(max_index)
    cnt = 0
    for p in range(n):
        c = lut[sem[p]]
        if c < 0:
            continue
        x = pts4[p, 0]
        y = pts4[p, 1]
        z = pts4[p, 2]
        r2 = x * x + y * y
        r2 = r2 + z * z
        if not (r2 <= r2_max):
            continue
        s = voxel_m[c]
        vx = np.floor(x / s)
        vy = np.floor(y / s)
        vz = np.floor(z / s)
        ok = abs(vx) <= lim and abs(vy) <= lim and abs(vz) <= lim
        if ok:
            ix = np.int64(vx) + axis_offset
            iy = np.int64(vy) + axis_offset
            iz = np.int64(vz) + axis_offset
        else:
            all_valid = False
            ix = iy = iz = 0
        kept[cnt] = p
        cls[cnt] = c
        keys[cnt] = (np.int64(c) << (3 * axis_bits)) | (ix << (2 * axis_bits)) | (iy << axis_bits) | iz
        valid[cnt] = ok
        cnt += 1
    return kept[:cnt], cls[:cnt], keys[:cnt], valid[:cnt], all_valid


@njit(**_JIT)
def majority_ids(ids: np.ndarray, rows: np.ndarray, starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """(M,) majority nonzero id of ``ids[rows[s:s+c]]`` per segment, -1 where zeros are at least as many.

    Ties between ids go to the smaller id.
    """
    m = starts.shape[0]
    out = np.full(m, -1, dtype=np.int64)
    width = 0
    for i in range(m):
        width = max(width, counts[i])
    buf = np.empty(width, dtype=np.int64)
    for i in range(m):
        s = starts[i]
        nz = 0
        first_id = np.int64(0)
        mixed = False
        for r in range(s, s + counts[i]):
            v = np.int64(ids[rows[r]])
            if v != 0:
                if nz == 0:
                    first_id = v
                elif v != first_id:
                    mixed = True
                buf[nz] = v
                nz += 1
        zeros = counts[i] - nz
        if nz <= zeros:
            continue
        if not mixed:  # one nonzero id, more often than zeros
            out[i] = first_id
            continue
        vals = np.sort(buf[:nz])
        best_id = vals[0]
        best_c = 0
        run_c = 0
        for q in range(nz):
            if q > 0 and vals[q] != vals[q - 1]:
                run_c = 0
            run_c += 1
            if run_c > best_c:
                best_c = run_c
                best_id = vals[q]
        if best_c > zeros:
            out[i] = best_id
    return out


@njit(**_JIT)
def group_points(
    lab: np.ndarray,
    first: np.ndarray,
    valid: np.ndarray,
    remap: np.ndarray,
    m: int,
    n_members: int,
    kept: np.ndarray,
    assignment: np.ndarray,
    with_assignment: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Members of the M instances, grouped: instance by instance, cell representatives first, scan order.

    The order is ``np.argsort(2 * inst + (not representative), kind="stable")[:n_members]`` with
    ``inst = remap[lab]`` (M for points in no instance, lab -1 included); representatives are the points
    ``first`` that are valid. Writes ``assignment[kept[p]] = inst`` for members when ``with_assignment``.

    Returns:
        (n_members,) int64 scan rows, (n_members,) int64 instance per row, (M,) int64 representatives per
        instance.
    """
    n = lab.shape[0]
    rep = np.zeros(n, dtype=np.bool_)
    for v in range(first.shape[0]):
        q = first[v]
        rep[q] = valid[q]
    n_keys = 2 * m + 2
    key = np.empty(n, dtype=np.int64)
    pos = np.zeros(n_keys + 1, dtype=np.int64)
    n_reps = np.zeros(m, dtype=np.int64)
    for p in range(n):
        l = lab[p]
        inst = remap[l] if l >= 0 else m
        k = 2 * inst
        if rep[p]:
            if inst < m:
                n_reps[inst] += 1
        else:
            k += 1
        key[p] = k
        pos[k + 1] += 1
    for q in range(n_keys):
        pos[q + 1] += pos[q]
    rows = np.empty(n_members, dtype=np.int64)
    inst_sorted = np.empty(n_members, dtype=np.int64)
    for p in range(n):
        k = key[p]
        at = pos[k]
        if at < n_members:
            rows[at] = kept[p]
            inst_sorted[at] = k >> 1
            if with_assignment:
                assignment[kept[p]] = k >> 1
        pos[k] = at + 1
    return rows, inst_sorted, n_reps


@njit(**_JIT)
def cluster_sizes(lab: np.ndarray, n_clusters: int) -> np.ndarray:
    """(n_clusters,) int64 number of points per label (labels < 0 ignored)."""
    out = np.zeros(n_clusters, dtype=np.int64)
    for p in range(lab.shape[0]):
        if lab[p] >= 0:
            out[lab[p]] += 1
    return out


@njit(**_JIT)
def compact_keys(keys: np.ndarray, axis_bits: int) -> tuple[np.ndarray, bool]:
    """Order-preserving compaction of cell keys with the item index appended: (R,) int64 composites.

    Each key field (class, ix, iy, iz) is shifted to start at its minimum and packed into just enough bits,
    and the index of the item fills the low bits: sorting the composites sorts by key, ties by index (what
    a stable argsort gives). Returns (composites, ok); ok is False when the fields do not fit in 62 bits.
    """
    r = keys.shape[0]
    mask = (np.int64(1) << axis_bits) - 1
    lo = np.full(4, np.iinfo(np.int64).max, dtype=np.int64)
    hi = np.full(4, -1, dtype=np.int64)
    for q in range(r):
        k = keys[q]
        f0 = k >> (3 * axis_bits)
        f1 = (k >> (2 * axis_bits)) & mask
        f2 = (k >> axis_bits) & mask
        f3 = k & mask
        lo[0] = min(lo[0], f0)
        hi[0] = max(hi[0], f0)
        lo[1] = min(lo[1], f1)
        hi[1] = max(hi[1], f1)
        lo[2] = min(lo[2], f2)
        hi[2] = max(hi[2], f2)
        lo[3] = min(lo[3], f3)
        hi[3] = max(hi[3], f3)
    bits = np.zeros(5, dtype=np.int64)
    total = 0
    for a in range(4):
        span = hi[a] - lo[a]
        b = 0
        while (np.int64(1) << b) <= span:
            b += 1
        bits[a] = b
        total += b
    b = 1  # index bits: at least 1 (the caller's mask uses max(1, bit_length(r - 1)))
    while (np.int64(1) << b) < r:
        b += 1
    bits[4] = b
    total += b
    out = np.empty(r, dtype=np.int64)
    if total > 62:
        return out, False
    for q in range(r):
        k = keys[q]
        c = (k >> (3 * axis_bits)) - lo[0]
        c = (c << bits[1]) | (((k >> (2 * axis_bits)) & mask) - lo[1])
        c = (c << bits[2]) | (((k >> axis_bits) & mask) - lo[2])
        c = (c << bits[3]) | ((k & mask) - lo[3])
        out[q] = (c << bits[4]) | q
    return out, True


@njit(**_JIT)
def decode_sorted(sorted_comp: np.ndarray, keys: np.ndarray, index_bits_mask: np.int64) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """From sorted composites (:func:`compact_keys`): ``np.unique(keys, return_index=True, return_inverse=True)``."""
    r = keys.shape[0]
    uniq = np.empty(r, dtype=np.int64)
    first = np.empty(r, dtype=np.int64)
    inv = np.empty(r, dtype=np.int64)
    u = -1
    prev = np.int64(0)
    for q in range(r):
        p = sorted_comp[q] & index_bits_mask
        k = keys[p]
        if q == 0 or k != prev:
            u += 1
            uniq[u] = k
            first[u] = p
            prev = k
        inv[p] = u
    return uniq[: u + 1], first[: u + 1], inv


@njit(**_JIT)
def scaled_reps(
    pts: np.ndarray, rows: np.ndarray, cls: np.ndarray, inv_tol: np.ndarray, rep_cls: np.ndarray, class_gap: float
) -> np.ndarray:
    """(V, 3) float64 ``float64(pts[rows, :3]) * inv_tol[cls]``, x shifted by ``float64(rep_cls) * class_gap``."""
    v = rows.shape[0]
    out = np.empty((v, 3), dtype=np.float64)
    for q in range(v):
        row = rows[q]
        s = inv_tol[cls[q]]
        out[q, 0] = np.float64(pts[row, 0]) * s
        out[q, 1] = np.float64(pts[row, 1]) * s
        out[q, 2] = np.float64(pts[row, 2]) * s
        out[q, 0] += np.float64(rep_cls[q]) * class_gap
    return out


@njit(**_JIT)
def fps_candidates(
    pts: np.ndarray,
    rows: np.ndarray,
    seg_start: np.ndarray,
    pref: np.ndarray,
    n_pref: np.ndarray,
    n_cand: np.ndarray,
    step_pref: np.ndarray,
    step_rest: np.ndarray,
    width: int,
) -> np.ndarray:
    """(3, B, width) float32 FPS candidates of B segments (see ``fps.segment_fps``).

    Slot j < n_pref: preferred point ``floor(j * step_pref)``; n_pref <= j < n_cand: ``pref + floor((j -
    n_pref) * step_rest)`` (float64 products, as the numpy expression); j >= n_cand: candidate 0 (padding).
    Point l of segment b is ``pts[rows[seg_start[b] + l], :3]``.
    """
    b_count = seg_start.shape[0]
    c3 = np.empty((3, b_count, width), dtype=np.float32)
    for b in range(b_count):
        s = seg_start[b]
        for j in range(width):
            if j < n_pref[b]:
                loc = np.int64(np.floor(np.float64(j) * step_pref[b]))
            elif j < n_cand[b]:
                loc = np.int64(np.float64(pref[b]) + np.floor(np.float64(j - n_pref[b]) * step_rest[b]))
            else:
                loc = 0
            row = rows[s + loc]
            c3[0, b, j] = pts[row, 0]
            c3[1, b, j] = pts[row, 1]
            c3[2, b, j] = pts[row, 2]
    return c3


@njit(**_JIT)
def radix_sort(a: np.ndarray) -> np.ndarray:
    """Sorted copy of non-negative int64 values (LSD radix sort, 11-bit digits, only the digits in use)."""
    n = a.shape[0]
    src = a.copy()
    if n < 2:
        return src
    hi = np.int64(0)
    for q in range(n):
        hi = max(hi, src[q])
    dst = np.empty(n, dtype=np.int64)
    count = np.empty(2049, dtype=np.int64)
    shift = 0
    while shift < 63 and (hi >> shift) > 0:
        count[:] = 0
        for q in range(n):
            count[((src[q] >> shift) & 2047) + 1] += 1
        for d in range(2048):
            count[d + 1] += count[d]
        for q in range(n):
            d = (src[q] >> shift) & 2047
            dst[count[d]] = src[q]
            count[d] += 1
        src, dst = dst, src
        shift += 11
    return src


@njit(**_JIT)
def voxel_mean_centroids(
    pts: np.ndarray, rows: np.ndarray, starts: np.ndarray, counts: np.ndarray, voxel_m: float
) -> np.ndarray:
    """(M, 3) float64 per segment (as :func:`segment_stats`): the mean over the occupied ``voxel_m`` voxels of
    the voxel's mean point. Every voxel of the surface counts once, however many returns it has: the centroid
    does not lean towards the sensor, where a LiDAR's points are densest."""
    m = starts.shape[0]
    out = np.empty((m, 3), dtype=np.float64)
    inv = 1.0 / voxel_m
    width = 1
    for i in range(m):
        width = max(width, counts[i])
    keys = np.empty(width, dtype=np.int64)
    for i in range(m):
        s = starts[i]
        c = counts[i]
        for r in range(c):
            row = rows[s + r]
            ix = np.int64(np.floor(pts[row, 0] * inv)) + 1048576
            iy = np.int64(np.floor(pts[row, 1] * inv)) + 1048576
            iz = np.int64(np.floor(pts[row, 2] * inv)) + 1048576
            keys[r] = (ix << 42) | (iy << 21) | iz
        order = np.argsort(keys[:c], kind="mergesort")
        sx = sy = sz = 0.0
        vx = vy = vz = 0.0
        nv = 0
        n_in = 0
        prev = keys[order[0]]
        for r in range(c + 1):
            if r == c or keys[order[r]] != prev:
                sx += vx / n_in
                sy += vy / n_in
                sz += vz / n_in
                nv += 1
                if r == c:
                    break
                prev = keys[order[r]]
                vx = vy = vz = 0.0
                n_in = 0
            row = rows[s + order[r]]
            vx += pts[row, 0]
            vy += pts[row, 1]
            vz += pts[row, 2]
            n_in += 1
        out[i, 0] = sx / nv
        out[i, 1] = sy / nv
        out[i, 2] = sz / nv
    return out
