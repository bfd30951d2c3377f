"""Collision kernels: the INTERPRET circle model and oriented-box overlap (separating axes).

Both exact kernels are elementwise over broadcast arrays of pair-steps. :func:`colliding_pairs`
runs them over cases x modes x agent pairs x steps, chunked over cases so memory stays bounded,
and prunes before the exact test:

1. per (case, mode, agent) the axis-aligned box of the whole trajectory, grown by the agent's
   bounding radius :func:`reach`; pairs whose grown boxes do not overlap cannot collide;
2. per surviving pair and step, the centre distance against the sum of bounding radii;
3. the exact kernel on the remaining pair-steps only.

Circle model (INTERPRET scorer): a vehicle of length ``l`` and width ``w`` is a row of circle
centres on its heading axis: ``l < 4``: 2 centres at ``+-(l - w)/2``; ``4 <= l < 8``: those and
the centre; ``l >= 8``: the centre, ``+-(l - w)/2`` and ``+-(l - w)/4``. Two vehicles collide
when some centre of one is strictly closer than ``(w1 + w2) / sqrt(3.8)`` to some centre of the
other. Box model (Waymo/Waymax overlap): boxes ``l x w`` centred on the position, rotated by the
heading, collide when their projections overlap with positive length on all four box axes
(touching is not a collision).

The kernels know nothing of agent types: a caller gives unsized agents (pedestrians, bicycles) a
nominal footprint or leaves them out (see :mod:`thomas_env.metrics.inputs`).
"""

from __future__ import annotations

import functools

import numpy as np

SQRT_3_8 = float(np.sqrt(3.8))
KERNELS = ("circles", "boxes")


def circle_offsets(length: np.ndarray, width: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Circle-centre offsets along the heading for the INTERPRET circle model.

    Args:
        length, width: (...) footprint [m].

    Returns:
        offsets (..., 5) [m] in the order ``0, +(l-w)/2, -(l-w)/2, +(l-w)/4, -(l-w)/4`` and
        mask (..., 5) bool telling which of the five centres the vehicle has.
    """
    length = np.asarray(length)
    width = np.asarray(width)
    dtype = np.result_type(length.dtype, width.dtype, np.float32)
    h = (length - width).astype(dtype) * dtype.type(0.5)
    z = np.zeros_like(h)
    off = np.stack([z, h, -h, 0.5 * h, -0.5 * h], axis=-1)
    short = length < 4.0
    long_ = length >= 8.0
    mask = np.stack(
        [~short, np.ones_like(short), np.ones_like(short), long_, long_], axis=-1
    )
    return off, mask


def circle_centres(
    xy: np.ndarray, yaw: np.ndarray, length: np.ndarray, width: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Circle centres (..., 5, 2) [m] and their mask (..., 5) for positions (..., 2)."""
    off, mask = circle_offsets(length, width)
    u = np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)
    return np.asarray(xy)[..., None, :] + off[..., :, None] * u[..., None, :], mask


def circles_collide(
    xy1: np.ndarray,
    yaw1: np.ndarray,
    length1: np.ndarray,
    width1: np.ndarray,
    xy2: np.ndarray,
    yaw2: np.ndarray,
    length2: np.ndarray,
    width2: np.ndarray,
) -> np.ndarray:
    """INTERPRET circle-model collision, elementwise over broadcast pair-steps.

    Args:
        xy1, xy2: (..., 2) positions [m].
        yaw1, yaw2: (...) headings [rad].
        length1, width1, length2, width2: (...) footprints [m].

    Returns:
        (...) bool, True where some centre pair is closer than ``(w1 + w2) / sqrt(3.8)``.
    """
    d = np.asarray(xy2) - np.asarray(xy1)  # relative position first: keeps precision
    shape = np.broadcast_shapes(
        d.shape[:-1], *(np.shape(v) for v in (yaw1, length1, width1, yaw2, length2, width2))
    )
    d = np.broadcast_to(d, shape + (2,)).reshape(-1, 2)
    flat = [np.broadcast_to(v, shape).ravel() for v in (yaw1, length1, width1, yaw2, length2,
                                                           width2)]
    # vehicles shorter than 8 m use only the first three centre slots: 3 x 3 pairs, not 5 x 5
    five = (flat[1] >= 8.0) | (flat[4] >= 8.0)
    if not five.any():
        return _circles_flat(d, *flat, slots=3).reshape(shape)
    out = np.empty(five.shape, bool)
    out[five] = _circles_flat(d[five], *(v[five] for v in flat), slots=5)
    short = ~five
    out[short] = _circles_flat(d[short], *(v[short] for v in flat), slots=3)
    return out.reshape(shape)


def _circles_flat(d, yaw1, length1, width1, yaw2, length2, width2, slots):
    """:func:`circles_collide` on flat (P,) arrays using the first ``slots`` centre slots.

    Arrays are laid out (slot, P) so that every elementwise loop runs over the long P axis.
    """
    o1 = _slot_offsets(length1, width1, slots)  # (slots, P); absent centres are NaN
    o2 = _slot_offsets(length2, width2, slots)
    c1, s1 = np.cos(yaw1), np.sin(yaw1)
    c2, s2 = np.cos(yaw2), np.sin(yaw2)
    # centre b of vehicle 2 minus centre a of vehicle 1: d + o2_b u2 - o1_a u1
    bx = d[:, 0] + o2 * c2  # (slots, P)
    by = d[:, 1] + o2 * s2
    ax = o1 * c1
    ay = o1 * s1
    dx = bx[None, :, :] - ax[:, None, :]  # (slots, slots, P)
    dy = by[None, :, :] - ay[:, None, :]
    d2 = dx * dx
    d2 += dy * dy
    th = (width1 + width2) / SQRT_3_8
    # fmin skips NaN (absent centres); an all-NaN column stays NaN and compares False
    best = np.fmin.reduce(d2.reshape(slots * slots, -1), axis=0)
    return best < th * th


def _slot_offsets(length: np.ndarray, width: np.ndarray, slots: int) -> np.ndarray:
    """(slots, P) contiguous centre offsets [m] for flat (P,) sizes, NaN for absent centres."""
    h = (length - width) * 0.5
    out = np.empty((slots,) + h.shape, dtype=h.dtype)
    out[0] = np.where(length >= 4.0, 0.0, np.nan)
    out[1] = h
    out[2] = -h
    if slots > 3:
        long_ = length >= 8.0
        out[3] = np.where(long_, 0.5 * h, np.nan)
        out[4] = np.where(long_, -0.5 * h, np.nan)
    return out


def boxes_overlap(
    xy1: np.ndarray,
    yaw1: np.ndarray,
    length1: np.ndarray,
    width1: np.ndarray,
    xy2: np.ndarray,
    yaw2: np.ndarray,
    length2: np.ndarray,
    width2: np.ndarray,
) -> np.ndarray:
    """Oriented-box overlap by the separating-axis theorem, elementwise over pair-steps.

    Args: as :func:`circles_collide`; boxes are ``length`` along the heading, ``width``
    across, centred on the position.

    Returns:
        (...) bool, True where the boxes overlap with positive area (touching is False).
    """
    d = np.asarray(xy2) - np.asarray(xy1)
    hl1, hw1 = 0.5 * np.asarray(length1), 0.5 * np.asarray(width1)
    hl2, hw2 = 0.5 * np.asarray(length2), 0.5 * np.asarray(width2)
    c1, s1 = np.cos(yaw1), np.sin(yaw1)
    c2, s2 = np.cos(yaw2), np.sin(yaw2)
    # |u1.u2| = |v1.v2| = |cos(dyaw)|, |u1.v2| = |v1.u2| = |sin(dyaw)|
    cc = np.abs(c1 * c2 + s1 * s2)
    ss = np.abs(s1 * c2 - c1 * s2)
    dx, dy = d[..., 0], d[..., 1]
    sep = np.abs(dx * c1 + dy * s1) >= hl1 + hl2 * cc + hw2 * ss  # axis u1
    sep |= np.abs(-dx * s1 + dy * c1) >= hw1 + hl2 * ss + hw2 * cc  # axis v1
    sep |= np.abs(dx * c2 + dy * s2) >= hl2 + hl1 * cc + hw1 * ss  # axis u2
    sep |= np.abs(-dx * s2 + dy * c2) >= hw2 + hl1 * ss + hw1 * cc  # axis v2
    return ~sep


_EXACT = {"circles": circles_collide, "boxes": boxes_overlap}


def reach(length: np.ndarray, width: np.ndarray, kernel: str = "circles") -> np.ndarray:
    """Per-agent bounding radius [m]: two agents farther apart than the sum cannot collide.

    Circles: the farthest centre ``|l - w| / 2`` plus the agent's share ``w / sqrt(3.8)`` of
    the threshold. Boxes: the half diagonal.
    """
    length = np.asarray(length)
    width = np.asarray(width)
    if kernel == "circles":
        return 0.5 * np.abs(length - width) + width / SQRT_3_8
    if kernel == "boxes":
        return 0.5 * np.hypot(length, width)
    raise ValueError(f"unknown collision kernel {kernel!r}; choose one of {KERNELS}")


@functools.lru_cache(maxsize=64)
def _upper_mask(n: int) -> np.ndarray:
    """(n, n) bool, True above the diagonal (pairs i < j), made once per ``n`` (read-only)."""
    m = np.triu(np.ones((n, n), bool), 1)
    m.flags.writeable = False
    return m


def _chunk_pairs(xy, yaw, length, width, valid, pair_mask, kernel, margin, window):
    """Colliding (b, k, i, j), i < j, for one chunk of cases.

    ``valid`` is (b, 1, n, t) (mode-independent) or (b, k, n, t), or None for all valid.
    """
    b, k, n, t, _ = xy.shape
    r = reach(length, width, kernel)  # (b, n)
    # pad T to whole windows (padding steps invalid) and view as (b, k, n, W, tw)
    tw = max(1, min(int(window), t))
    nw = -(-t // tw)
    pad = nw * tw - t
    if pad:
        xy = np.concatenate([xy, np.repeat(xy[:, :, :, -1:], pad, axis=3)], axis=3)
        yaw = np.concatenate([yaw, np.repeat(yaw[:, :, :, -1:], pad, axis=3)], axis=3)
        if valid is None:
            valid = np.ones((b, 1, n, t), bool)
        valid = np.concatenate([valid, np.zeros(valid.shape[:3] + (pad,), bool)], axis=3)
    kv = 1 if valid is None else valid.shape[1]
    big = np.asarray(np.inf, xy.dtype)
    # only pairs i < j that the mask asks for, as (b, n, n) matrices
    pmu = (pair_mask | pair_mask.transpose(0, 2, 1)) & _upper_mask(n)[None]
    empty = np.zeros(0, np.int64)
    if not pmu.any():
        return empty, empty, empty, empty
    # 1. per-window AABBs of each (b, k, n), grown by the reach (windows where an agent is
    # absent have lo = inf > hi = -inf and never overlap); first the union over modes per
    # case, which prunes most pairs cheaply, then per mode for the pairs left
    # (reductions over the last, contiguous axis of per-coordinate planes: several times
    # faster than over a middle axis, and min / max are exact whatever the order)
    lo = np.empty((2, b, k, n, nw), xy.dtype)
    hi = np.empty((2, b, k, n, nw), xy.dtype)
    vw = None if valid is None else valid.reshape(b, kv, n, nw, tw)
    for c in (0, 1):
        v = xy[..., c].reshape(b, k, n, nw, tw)
        if vw is None:
            v = np.ascontiguousarray(v)
            np.min(v, axis=-1, out=lo[c])
            np.max(v, axis=-1, out=hi[c])
        else:
            np.min(np.where(vw, v, big), axis=-1, out=lo[c])
            np.max(np.where(vw, v, -big), axis=-1, out=hi[c])
    lo -= r[None, :, None, :, None]
    hi += r[None, :, None, :, None]
    ulo, uhi = lo.min(axis=2), hi.max(axis=2)  # (2, b, n, nw) union over modes
    # the union boxes of i and j overlap (in some window), as (b, n, n, nw) matrices
    ovm = pmu[..., None]
    for c in (0, 1):
        lc, hc = ulo[c], uhi[c]
        ovm = ovm & (lc[:, :, None] < hc[:, None, :]) & (lc[:, None, :] < hc[:, :, None])
    qb, qi, qj = np.nonzero(ovm.any(axis=-1) if nw > 1 else ovm[..., 0])  # (Q,) case and pair
    if qb.size == 0:
        return empty, empty, empty, empty
    if k == 1 and nw == 1:  # one mode, one window: the union test was the whole test
        cb, ci, cj = qb, qi, qj
        ck = cw = np.zeros_like(qb)
    else:
        ov = np.broadcast_to(ovm[qb, qi, qj][:, None, :], (qb.size, k, nw)).copy()  # (Q,k,nw)
        if k > 1:  # with one mode the union is that mode's boxes: tested already
            for c in (0, 1):
                li_, hi_ = lo[c][qb, :, qi], hi[c][qb, :, qi]  # (Q, k, nw)
                lj_, hj_ = lo[c][qb, :, qj], hi[c][qb, :, qj]
                ov &= (li_ < hj_) & (lj_ < hi_)
        q, ck, cw = np.nonzero(ov)
        if q.size == 0:
            return empty, empty, empty, empty
        cb, ci, cj = qb[q], qi[q], qj[q]
    bk = cb * k + ck
    # 2. per-step bounding-radius test inside the overlapping windows
    xf = xy.reshape(b * k * n * nw, tw, 2)
    fi = (bk * n + ci) * nw + cw
    fj = (bk * n + cj) * nw + cw
    dd = np.take(xf, fj, axis=0) - np.take(xf, fi, axis=0)  # (P, tw, 2)
    rf = r.reshape(-1)
    rr = np.take(rf, cb * n + ci) + np.take(rf, cb * n + cj) + margin
    dx, dy = dd[..., 0], dd[..., 1]
    near = dx * dx + dy * dy < (rr * rr)[:, None]
    if valid is not None:
        vf = valid.reshape(b * kv * n * nw, tw)
        kq = ck if kv > 1 else 0
        near &= np.take(vf, ((cb * kv + kq) * n + ci) * nw + cw, axis=0)
        near &= np.take(vf, ((cb * kv + kq) * n + cj) * nw + cw, axis=0)
    flat = np.flatnonzero(near)
    if flat.size == 0:
        return empty, empty, empty, empty
    p, s = np.divmod(flat, tw)
    di = dd.reshape(-1, 2)[flat]
    yf = yaw.reshape(-1)
    yi, yj = np.take(yf, fi[p] * tw + s), np.take(yf, fj[p] * tw + s)
    bb, ii, jj = cb[p], ci[p], cj[p]
    lf, wf = length.reshape(-1), width.reshape(-1)
    gi, gj = bb * n + ii, bb * n + jj
    li, wi, lj, wj = np.take(lf, gi), np.take(wf, gi), np.take(lf, gj), np.take(wf, gj)
    if kernel == "circles":
        # centres lie on each heading axis: a centre of j is at least |d.v_i| - (l_j - w_j)/2
        # from i's axis, so a collision needs |d.v_i| < threshold + |l_j - w_j|/2 (and vice versa)
        th = (wi + wj) / SQRT_3_8 + margin
        ok = np.abs(di[:, 1] * np.cos(yi) - di[:, 0] * np.sin(yi)) < th + 0.5 * np.abs(lj - wj)
        ok &= np.abs(di[:, 1] * np.cos(yj) - di[:, 0] * np.sin(yj)) < th + 0.5 * np.abs(li - wi)
        if not ok.all():
            p, di, yi, yj = p[ok], di[ok], yi[ok], yj[ok]
            li, wi, lj, wj = li[ok], wi[ok], lj[ok], wj[ok]
    # 3. exact kernel on the surviving pair-steps (relative position: i at the origin)
    if p.size == 0:
        return empty, empty, empty, empty
    hit = _EXACT[kernel](np.zeros_like(di), yi, li, wi, di, yj, lj, wj)
    q = p[hit]
    if q.size == 0:
        return empty, empty, empty, empty
    # one entry per (b, k, i, j): windows of a pair are consecutive in the nonzero order
    key = np.unique((cb[q] * k + ck[q]) * (n * n) + ci[q] * n + cj[q])
    bk, ij = np.divmod(key, n * n)
    ob, ok_ = np.divmod(bk, k)
    oi, oj = np.divmod(ij, n)
    return ob, ok_, oi, oj


def colliding_pairs(
    xy: np.ndarray,
    yaw: np.ndarray,
    length: np.ndarray,
    width: np.ndarray,
    valid: np.ndarray | None = None,
    pair_mask: np.ndarray | None = None,
    *,
    kernel: str = "circles",
    chunk_cases: int = 32,
    window: int = 30,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Agent pairs that collide at some step of a mode.

    Only the same step of the same mode is compared.

    Args:
        xy: (B, K, N, T, 2) positions [m].
        yaw: (B, K, N, T) headings [rad].
        length, width: (B, N) footprints [m].
        valid: (B, K, N, T) or (B, N, T) bool, where an agent takes part (default all).
        pair_mask: (B, N, N) bool, pairs to check (symmetrised; the diagonal is ignored;
            default all pairs).
        kernel: ``"circles"`` or ``"boxes"``.
        chunk_cases: cases per chunk; peak memory grows with ``chunk_cases * K * N^2``.
        window: steps per pruning window (bounding boxes are taken per window of steps).

    Returns:
        index arrays ``(b, k, i, j)`` with ``i < j``, one entry per colliding pair and mode,
        sorted by case.
    """
    if kernel not in _EXACT:
        raise ValueError(f"unknown collision kernel {kernel!r}; choose one of {KERNELS}")
    xy = np.asarray(xy)
    bsz, k, n, t, _ = xy.shape
    yaw = np.asarray(yaw)
    length = np.asarray(length, dtype=xy.dtype)
    width = np.asarray(width, dtype=xy.dtype)
    if valid is not None:
        valid = np.asarray(valid, bool)
        if valid.ndim == 3:
            valid = valid[:, None]
        if valid.all():
            valid = None
    if pair_mask is None:
        pair_mask = np.ones((bsz, n, n), bool)
    # slack on the pruning tests, relative to the coordinates' float precision
    eps = np.finfo(xy.dtype).eps if np.issubdtype(xy.dtype, np.floating) else 1e-16
    scale = max(float(xy.max(initial=0.0)), -float(xy.min(initial=0.0))) if xy.size else 0.0
    if not np.isfinite(scale):  # NaN/inf of entries that ``valid`` masks: scale the rest
        fin = np.abs(xy[np.isfinite(xy)])
        scale = float(fin.max()) if fin.size else 0.0
    margin = 1e-6 + 64 * eps * (1.0 + scale)
    modes = None
    if valid is not None and valid.shape[1] == k > 1:
        # modes in which no agent takes part (padding modes) cannot collide: leave them out
        used = valid.any(axis=(0, 2, 3))
        if not used.any() and bsz:
            empty = np.zeros(0, np.int64)
            return empty, empty.copy(), empty.copy(), empty.copy()
        if not used.all():
            modes = np.flatnonzero(used)
            xy, yaw, valid = xy[:, modes], yaw[:, modes], valid[:, modes]
    out = ([], [], [], [])
    for b0 in range(0, bsz, max(int(chunk_cases), 1)):
        b1 = min(b0 + chunk_cases, bsz)
        res = _chunk_pairs(
            xy[b0:b1], yaw[b0:b1], length[b0:b1], width[b0:b1],
            None if valid is None else valid[b0:b1], pair_mask[b0:b1], kernel, margin, window,
        )
        out[0].append(res[0] + b0)
        out[1].append(res[1] if modes is None else modes[res[1]])
        out[2].append(res[2])
        out[3].append(res[3])
    if len(out[0]) == 1:
        return tuple(o[0].astype(np.int64) for o in out)
    return tuple(np.concatenate(o).astype(np.int64) for o in out)


def collision_matrix(
    xy: np.ndarray,
    yaw: np.ndarray,
    length: np.ndarray,
    width: np.ndarray,
    valid: np.ndarray | None = None,
    pair_mask: np.ndarray | None = None,
    *,
    kernel: str = "circles",
    chunk_cases: int = 32,
    window: int = 30,
) -> np.ndarray:
    """(B, K, N, N) symmetric bool: pair (i, j) collides at some step of mode k.

    Same arguments as :func:`colliding_pairs` (a dense view of its result).
    """
    b, k, n = np.shape(xy)[:3]
    out = np.zeros((b, k, n, n), bool)
    bb, kk, ii, jj = colliding_pairs(
        xy, yaw, length, width, valid, pair_mask, kernel=kernel, chunk_cases=chunk_cases,
        window=window,
    )
    out[bb, kk, ii, jj] = True
    out[bb, kk, jj, ii] = True
    return out
