"""lanelet2 OSM maps (``.osm`` lat/lon, ``.osm_xy`` metric x/y): pure-Python reader and writer.

Reading follows lanelet2's own loader (``lanelet2.io.load`` with
``UtmProjector(Origin(0, 0))``) and routing graph closely enough that a test checks both give the
same lanelets and relations:

* **Projection**: ``.osm`` nodes carry ``lat``/``lon`` and are projected with UTM from origin
  (0, 0) (:mod:`thomas_env.data.utm`, agreeing with lanelet2 to nanometres); ``.osm_xy`` nodes
  carry metric ``x``/``y`` attributes, used as they are.
* **Lanelets** are ``relation type=lanelet`` with ``way role=left`` and ``way role=right``
  members. Their bounds are **aligned** as lanelet2 does (``geometry::align``): the left bound is
  reversed when the right bound's middle point is not on its right, then the right bound is
  reversed when the (aligned) left bound's middle point is not on its left. Both then run in the
  driving direction.
* **Bounds made of several ways** (``role=left`` or ``role=right`` repeated, as in 9 of the 12
  real INTERACTION v1.2 maps) are **chained**: the ways must meet end to end, each end at most
  one other, in any member order and drawing direction (a way is reversed where needed). Two ends
  meet when they are the same node, or, with different node ids, when their points are at most
  :data:`CHAIN_TOLERANCE` (1e-6 m) apart; a joint is one point (the earlier way's, in the
  canonical order below). The chain is taken in the direction of its first member as drawn (as
  lanelet2 assembles an area's ring from several ways; lanelet2 1.2.3 itself refuses several ways
  per lanelet side: ``loadRobust`` lists an error for the lanelet and gives it an empty bound),
  then aligned like a single way. A side whose ways do not form one chain is skipped (see
  below): a gap (the ways form separate pieces), a fork (three or more way ends at one point), a
  closed loop (also a way that ends where it starts), a way named twice, or a chain that crosses
  or touches itself (shapely ``LineString.is_simple``). ``report.chained`` lists the lanelets with
  chained sides, ``report.lanelets_chained`` counts them.

  A chained bound gets a **synthetic bound id** (``LaneGraph.left_bound_ids`` /
  ``right_bound_ids``): one per distinct chain (the same ways, whatever their order), numbered
  from the largest node, way or relation id in the file plus 1 in the order the chains first
  appear in the loaded lanelets. It is never a way id of the file: a way of a chain is often
  another lanelet's single bound. Its ``bound_types`` entry is the ways' (type, subtype) when
  they agree, otherwise that of the longest way. The **canonical order** of a chain is the one
  of its two directions whose way id sequence is lexicographically smaller.
* **Successors** are found by point identity, as lanelet2's routing graph does: lanelet j
  follows lanelet i when i's left and right bounds end at the very nodes (same ids) where j's
  left and right bounds start (for a chained bound: the end nodes of the chain after
  alignment).
* **Neighbours**: lanelet j is the left neighbour of i when i's left bound is j's right bound
  (the same way, or the same chain of ways, running the same way after alignment); right
  neighbours are the mirror pairs. A chained bound is never the same bound as one of its ways
  alone (lanelet2 compares line strings, not points).
  (lanelet2 splits these into lane-changeable ``left`` and non-changeable ``adjacentLeft``
  relations by line type; both are neighbours here, the line types are kept in
  ``LaneGraph.bound_types``.)
* Centerlines are the mean of both bounds resampled to ``num_points`` (10, as the paper does).

Real maps are messy. What can be decided about one lanelet alone never fails the map:

* lanelets that cannot be built although the file is well formed (no left or no right bound,
  a side of several ways that do not form one chain, a bound way with fewer than two nodes, a
  way in both bounds) are **always skipped**, in strict mode too, and each is listed in
  ``report.skipped`` with its relation id and the reason;
* **dangling references** (a lanelet member way, or a bound's node, that is not in the file),
  bad node coordinates (not a finite number, a latitude outside [-90, 90] or a longitude
  outside [-180, 180], a position that does not project to |x|, |y| <= 1e12 m) and
  **duplicate ids** (two nodes, two ways, or two relations of which one is a lanelet, with one
  id; the error names both lines) are errors of the file:
  :class:`~thomas_env.errors.DataError` naming the file, the element (``relation 20``,
  ``way 11``, ``node 7``) and the field, unless ``lenient=True``, which skips the affected
  lanelets and nodes (of duplicates, the first element is kept and the later ones skipped)
  and reports each;
* an id that is not an integer of at most 19 digits (int64) always raises;
* a file that is not XML, or not an ``<osm>`` document, always raises.

Only lanelets are read: areas (``type=multipolygon``, e.g. self-intersecting keep-out zones) and
regulatory elements are ignored, so their defects cannot break a map.

:func:`write_osm` writes lanelet2-style files back (nodes, ways, ``relation type=lanelet``),
sharing one way per shared bound id and one node per successor junction, so that
``read_osm(write_osm(g))`` gives the same ids, bounds (to well under 1 mm) and relations. A
chained bound is written as **one way** (its synthetic id, all its points): the lane graph holds
one polyline per bound, and a map with one way per side is one that lanelet2 loads whole, so
``read_osm(write_osm(read_osm(m)))`` gives the same lane graph as ``read_osm(m)`` (ids, bound
ids, bounds, relations, bound types) and writing it again gives the same bytes.
"""

from __future__ import annotations

import math
import re
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import NamedTuple

import numpy as np

from thomas_env.data._format import fixed_all
from thomas_env.data.report import LoadReport
from thomas_env.data.utm import latlon_to_local, local_to_latlon
from thomas_env.datatypes import LaneGraph
from thomas_env.errors import ConfigError, DataError

MAP_SUFFIXES = (".osm", ".osm_xy")


def map_format(path: str | Path) -> str:
    """``"osm"`` or ``"osm_xy"`` from the file name; DataError for anything else."""
    suffix = Path(path).suffix.lower()
    if suffix == ".osm":
        return "osm"
    if suffix == ".osm_xy":
        return "osm_xy"
    raise DataError(
        f"unknown map file type {suffix or '(none)'!r}: expected .osm or .osm_xy",
        file=path, field="suffix",
    )


# --------------------------------------------------------------------------------------------
# geometry helpers (lanelet2's align / signedDistance, 2-D)


def _left_of(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> bool:
    return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) > 0


def signed_distance(ls: np.ndarray, p: np.ndarray) -> float:
    """Signed distance [m] of point ``p`` (2,) to polyline ``ls`` (n, 2): > 0 on its left.

    Mirrors lanelet2's ``geometry::signedDistance``: the closest segment decides the side, with
    lanelet2's correction when the closest point is a segment's end vertex.
    """
    if len(ls) == 1:
        return float(np.hypot(*(p - ls[0])))
    a = ls[:-1]
    d = ls[1:] - a
    l2 = (d * d).sum(axis=1)
    w = p - a
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(l2 > 0, (w * d).sum(axis=1) / np.where(l2 > 0, l2, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    proj = a + t[:, None] * d
    dist = np.hypot(*(p - proj).T)
    k = int(np.argmin(dist))
    seg1, seg2 = ls[k], ls[k + 1]
    is_left = _left_of(seg1, seg2, p)
    if t[k] == 1.0 and k + 2 < len(ls):
        nxt = ls[k + 2]
        if is_left != _left_of(seg2, nxt, p) and is_left == _left_of(seg1, seg2, nxt):
            is_left = not is_left
    return float(dist[k]) if is_left else -float(dist[k])


def _middle(ls: np.ndarray) -> np.ndarray:
    return ls[len(ls) // 2] if len(ls) > 2 else 0.5 * (ls[0] + ls[-1])


def align_bounds(left: np.ndarray, right: np.ndarray) -> tuple[bool, bool]:
    """lanelet2's ``geometry::align``: whether to reverse (left, right) so both run forward."""
    if (len(left) <= 1 and len(right) <= 1) or len(left) == 0 or len(right) == 0:
        return False, False
    inv_l = inv_r = False
    if not signed_distance(left, _middle(right)) < 0 and len(left) > 1:
        left = left[::-1]
        inv_l = True
    if not signed_distance(right, _middle(left)) > 0 and len(right) > 1:
        inv_r = True
    return inv_l, inv_r


def _pad(polys: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(M, P, 2) polylines padded by repeating their last point, and (M,) point counts."""
    n = np.asarray([len(q) for q in polys], dtype=np.int64)
    p = int(n.max(initial=1))
    out = np.empty((len(polys), p, 2))
    for i, q in enumerate(polys):
        out[i, : len(q)] = q
        out[i, len(q):] = q[-1]
    return out, n


def _middles(pts: np.ndarray, n: np.ndarray) -> np.ndarray:
    rows = np.arange(len(n))
    mid = pts[rows, n // 2]
    ends = 0.5 * (pts[rows, 0] + pts[rows, n - 1])
    return np.where((n > 2)[:, None], mid, ends)


def _signed_distances(pts: np.ndarray, n: np.ndarray, p: np.ndarray) -> np.ndarray:
    """:func:`signed_distance` of points ``p`` (M, 2) to padded polylines (M, P, 2), batched."""
    m, width = pts.shape[:2]
    if width < 2:
        return np.hypot(*(p - pts[:, 0]).T)
    a = pts[:, :-1]
    d = pts[:, 1:] - a
    l2 = (d * d).sum(axis=-1)
    w = p[:, None, :] - a
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(l2 > 0, (w * d).sum(axis=-1) / np.where(l2 > 0, l2, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    proj = a + t[..., None] * d
    dist = np.hypot(proj[..., 0] - p[:, None, 0], proj[..., 1] - p[:, None, 1])
    seg = np.arange(width - 1)[None, :]
    dist = np.where(seg < (n - 1)[:, None], dist, np.inf)
    k = np.argmin(dist, axis=1)
    rows = np.arange(m)
    s1, s2 = pts[rows, k], pts[rows, k + 1]

    def left_of(a_, b_, q_):
        return (b_[:, 0] - a_[:, 0]) * (q_[:, 1] - a_[:, 1]) - (
            b_[:, 1] - a_[:, 1]) * (q_[:, 0] - a_[:, 0]) > 0

    is_left = left_of(s1, s2, p)
    corner = (t[rows, k] == 1.0) & (k + 2 < n)
    if corner.any():
        nxt = pts[rows, np.minimum(k + 2, width - 1)]
        flip = corner & (is_left != left_of(s2, nxt, p)) & (is_left == left_of(s1, s2, nxt))
        is_left = np.where(flip, ~is_left, is_left)
    dk = dist[rows, k]
    dk = np.where(n == 1, np.hypot(*(p - pts[:, 0]).T), dk)
    return np.where(is_left | (n == 1), dk, -dk)


def _align_batch(lefts: list[np.ndarray], rights: list[np.ndarray]) -> tuple[np.ndarray, ...]:
    """:func:`align_bounds` for many lanelets at once: (M,) bool arrays (inv_left, inv_right)."""
    lp, ln = _pad(lefts)
    rp, rn = _pad(rights)
    inv_l = ~(_signed_distances(lp, ln, _middles(rp, rn)) < 0) & (ln > 1)
    # the middle point of the (possibly reversed) left bound
    rows = np.arange(len(ln))
    mid_rev = lp[rows, ln - 1 - ln // 2]
    mid_l = np.where((ln > 2)[:, None], np.where(inv_l[:, None], mid_rev, lp[rows, ln // 2]),
                     0.5 * (lp[rows, 0] + lp[rows, ln - 1]))
    inv_r = ~(_signed_distances(rp, rn, mid_l) > 0) & (rn > 1)
    return inv_l, inv_r


def _resample_batch(polys: list[np.ndarray], num: int) -> np.ndarray:
    """(M, num, 2): each polyline resampled to ``num`` points equally spaced in arc length
    (as :func:`~thomas_env.geometry.frames.resample_polyline`, batched)."""
    pts, n = _pad(polys)
    m, width = pts.shape[:2]
    if width == 1:
        return np.repeat(pts, num, axis=1)
    seg = np.hypot(*np.diff(pts, axis=1).transpose(2, 0, 1))
    s = np.concatenate([np.zeros((m, 1)), np.cumsum(seg, axis=1)], axis=1)
    total = s[:, -1]
    ok = total > 0
    sn = s / np.where(ok, total, 1.0)[:, None]
    u = np.linspace(0.0, 1.0, num)
    off = 2.0 * np.arange(m)
    flat = (sn + off[:, None]).ravel()
    q = (u[None, :] + off[:, None]).ravel()
    idx = np.searchsorted(flat, q, side="right") - 1
    base = np.repeat(np.arange(m) * width, num)
    hi = base + np.repeat(np.maximum(n - 2, 0), num)
    idx = np.clip(idx, base, hi)
    p0 = pts.reshape(-1, 2)[idx]
    p1 = pts.reshape(-1, 2)[idx + 1]
    s0 = flat[idx]
    s1 = flat[idx + 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        fr = np.where(s1 > s0, (q - s0) / np.where(s1 > s0, s1 - s0, 1.0), 0.0)
    out = (p0 + np.clip(fr, 0.0, 1.0)[:, None] * (p1 - p0)).reshape(m, num, 2)
    rows = np.arange(m)
    out[:, 0] = pts[:, 0]
    out[:, -1] = pts[rows, n - 1]
    out[~ok] = pts[~ok, :1]
    return out


def lanelet_centerlines(lefts: list[np.ndarray], rights: list[np.ndarray],
                            num: int = 10) -> np.ndarray:
    """(M, num, 2) centerlines, the batched twin of
    :func:`~thomas_env.geometry.frames.centerline_from_bounds` (same rule: both bounds resampled
    to ``4 * max(num, points)`` points by relative arc length, averaged, resampled to ``num``)."""
    m = len(lefts)
    if m == 0:
        return np.zeros((0, num, 2))
    out = np.empty((m, num, 2))
    sizes = np.asarray([max(num, len(a), len(b), 2) * 4 for a, b in zip(lefts, rights,
                                                                          strict=True)])
    for size in np.unique(sizes).tolist():
        idx = np.flatnonzero(sizes == size)
        lb = _resample_batch([lefts[i] for i in idx], size)
        rb = _resample_batch([rights[i] for i in idx], size)
        mid = 0.5 * (lb + rb)
        out[idx] = _resample_batch(list(mid), num)
    return out


# --------------------------------------------------------------------------------------------
# reader


_INT = re.compile(r"^\s*[-+]?[0-9]{1,19}\s*$")
_ID_MAX = 2**63 - 1


def _int_attr(el, name: str, path: Path, what: str) -> int:
    v = el.get(name)
    if v is not None and _INT.match(v) and abs(int(v)) <= _ID_MAX:
        return int(v)
    shown = v if v is None or len(v) <= 40 else v[:37] + "..."
    raise DataError(f"{what} has {'no' if v is None else 'a bad'} {name} {shown!r}"
                    + ("" if v is None else " (an integer id of at most 19 digits is needed)"),
                    file=path, row=f"{what}", field=name)


def _coordinate(v: str | None, name: str) -> tuple[float | None, str]:
    """(value, "") or (None, reason) for a node coordinate attribute."""
    shown = v if v is None or len(v) <= 40 else v[:37] + "..."
    if v is None:
        return None, f"missing {name} {shown!r}"
    try:
        if "_" in v:  # Python's float() takes "1_0"; no map writer means 10
            raise ValueError(v)
        f = float(v)
    except ValueError:
        return None, f"bad {name} {shown!r}"
    if not math.isfinite(f):
        return None, f"bad {name} {shown!r}"
    limit = {"lat": 90.0, "lon": 180.0}.get(name)
    if limit is not None and not -limit <= f <= limit:
        return None, f"{name} {f:g} outside [-{limit:g}, {limit:g}]"
    return f, ""


def _element_lines(path: Path, wanted: set[tuple[str, int]]) -> dict[tuple[str, int], list[int]]:
    """1-based lines of the ``<node>``/``<way>``/``<relation>`` start tags whose (tag, id) is in
    ``wanted`` (a second, streaming parse on the error path: ElementTree keeps no lines)."""
    import xml.parsers.expat

    found: dict[tuple[str, int], list[int]] = {}
    parser = xml.parsers.expat.ParserCreate()

    def start(tag, attrs) -> None:
        v = attrs.get("id")
        if v is None or not _INT.match(v):
            return
        key = (tag, int(v))
        if key in wanted:
            found.setdefault(key, []).append(parser.CurrentLineNumber)

    parser.StartElementHandler = start
    try:
        with open(path, "rb") as f:
            parser.ParseFile(f)
    except (xml.parsers.expat.ExpatError, OSError, LookupError, ValueError):
        pass
    return found


def _duplicate(tag: str, eid: int, lines: list[int]) -> str:
    """``duplicate node id 7 (lines 3 and 9)``."""
    if len(lines) < 2:
        return f"duplicate {tag} id {eid}"
    shown = [str(x) for x in lines[:5]]
    more = " ..." if len(lines) > 5 else ""
    return f"duplicate {tag} id {eid} (lines {', '.join(shown[:-1])} and {shown[-1]}{more})"


# --------------------------------------------------------------------------------------------
# bounds made of several ways


CHAIN_TOLERANCE = 1e-6
"""[m] Two way ends with different node ids still join in a chained bound when their projected
points are at most this far apart (a node id shared by both ends always joins them)."""


class _Chain(NamedTuple):
    """One lanelet side made of several ways, joined end to end, in canonical order."""

    ways: tuple[tuple[int, bool], ...]  # (way id, runs as drawn?) along the chain
    nodes: tuple[int, ...]  # node ids along the chain (a joint once: the earlier way's end)
    points: np.ndarray  # (n, 2) [m], the points of ``nodes``


def _ids_text(ids: list[int]) -> str:
    shown = ", ".join(str(w) for w in ids[:8])
    return shown + (f", ... ({len(ids)} in all)" if len(ids) > 8 else "")


def _chain_ways(wids: list[int], nodes: list[list[int]], pts: list[np.ndarray],
                tol: float = CHAIN_TOLERANCE) -> _Chain | str:
    """Join the ways of one lanelet side end to end, or say why they do not form one chain.

    Args:
        wids: k >= 2 way ids in member order.
        nodes: their node id lists (each >= 2 nodes).
        pts: their (n_i, 2) points [m].
        tol: [m] ends with different node ids join when at most this far apart.

    Returns:
        The chain in canonical order (of the two directions of the chain, the one whose way id
        sequence is lexicographically smaller, so every lanelet naming the same ways gets the
        same chain whatever their member order and drawing directions), or the reason text
        ("do not meet end to end ...", "fork at node 5 ...", "form a closed loop", "cross
        themselves ...", "name way 11 twice").
    """
    k = len(wids)
    seen: set[int] = set()
    for w in wids:
        if w in seen:
            return f"name way {w} twice"
        seen.add(w)
    # the 2k way ends: end e belongs to way e // 2, its start (e even) or its end (e odd)
    parent = list(range(2 * k))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    def union(a: int, b: int) -> None:
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)

    end_node = [nodes[e // 2][-(e % 2)] for e in range(2 * k)]
    end_xy = [pts[e // 2][-(e % 2)] for e in range(2 * k)]
    by_node: dict[int, int] = {}
    grid: dict[tuple[int, int], list[int]] = {}
    for e in range(2 * k):
        if end_node[e] in by_node:
            union(by_node[end_node[e]], e)
        else:
            by_node[end_node[e]] = e
        x, y = float(end_xy[e][0]), float(end_xy[e][1])
        cx, cy = math.floor(x / tol), math.floor(y / tol)
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for f in grid.get((cx + dx, cy + dy), ()):
                    if math.hypot(end_xy[f][0] - x, end_xy[f][1] - y) <= tol:
                        union(f, e)
        grid.setdefault((cx, cy), []).append(e)
    joints: dict[int, list[int]] = {}
    for e in range(2 * k):
        joints.setdefault(find(e), []).append(e)
    for i in range(k):
        if find(2 * i) == find(2 * i + 1):
            return (f"include way {wids[i]}, which ends where it starts (at node "
                    f"{end_node[2 * i]})")
    for ends in joints.values():
        if len(ends) > 2:
            return (f"fork at node {end_node[ends[0]]} ({len(ends)} way ends meet there; a "
                    "chain joins two at a time)")
    # ways joined through their joints: one piece, or a gap
    wparent = list(range(k))

    def wfind(a: int) -> int:
        while wparent[a] != a:
            wparent[a] = wparent[wparent[a]]
            a = wparent[a]
        return a

    for ends in joints.values():
        if len(ends) == 2:
            a, b = wfind(ends[0] // 2), wfind(ends[1] // 2)
            wparent[max(a, b)] = min(a, b)
    pieces = len({wfind(i) for i in range(k)})
    if pieces > 1:
        return (f"do not meet end to end: they form {pieces} separate pieces (a gap; "
                f"ways must share end nodes or end points within {tol:g} m)")
    open_ends = [e for e in range(2 * k) if len(joints[find(e)]) == 1]
    if not open_ends:
        return "form a closed loop"
    order: list[tuple[int, bool]] = []  # (way index, runs as drawn?)
    e = open_ends[0]
    while True:
        i, at_end = divmod(e, 2)
        order.append((i, at_end == 0))
        other = 2 * i + 1 - at_end
        nxt = [f for f in joints[find(other)] if f != other]
        if not nxt:
            break
        e = nxt[0]
    seq = [wids[i] for i, _ in order]
    if seq[::-1] < seq:
        order = [(i, not fwd) for i, fwd in reversed(order)]
    chain_nodes: list[int] = []
    chain_pts: list[np.ndarray] = []
    for n, (i, fwd) in enumerate(order):
        nd = nodes[i] if fwd else nodes[i][::-1]
        p = pts[i] if fwd else pts[i][::-1]
        chain_nodes.extend(nd if n == 0 else nd[1:])
        chain_pts.append(p if n == 0 else p[1:])
    points = np.ascontiguousarray(np.concatenate(chain_pts, axis=0))
    import shapely

    if not shapely.LineString(points).is_simple:
        return "cross themselves when joined end to end (the chained bound is not simple)"
    return _Chain(tuple((wids[i], fwd) for i, fwd in order), tuple(chain_nodes), points)


def _chain_types(chain: _Chain, ways: dict, lengths: dict[int, float]) -> tuple[str, str]:
    """(type, subtype) of a chained bound: the ways' own when they all agree, else those of the
    longest way (the first of equally long ones in chain order)."""
    best = None
    best_len = -1.0
    for wid, _ in chain.ways:
        if lengths[wid] > best_len:
            best, best_len = wid, lengths[wid]
    t = ways[best][1]
    return (t.get("type", "") or "", t.get("subtype", "") or "")


def _next_free_id(used: set[int]):
    """A function giving ids not in ``used``: above the largest used one (smallest unused
    positive ones if that would pass int64), each once."""
    state = [max(max(used, default=0), 0) + 1]

    def take() -> int:
        v = state[0]
        if v > _ID_MAX:
            v = 1
        while v in used:
            v += 1
        used.add(v)
        state[0] = v + 1
        return v

    return take


def read_osm(
    path: str | Path,
    *,
    num_points: int = 10,
    lenient: bool = False,
    report: LoadReport | None = None,
) -> LaneGraph:
    """Read a lanelet2 map into a :class:`LaneGraph` (see the module docstring for the rules).

    Args:
        path: ``.osm`` (lat/lon, projected with UTM from origin (0, 0)) or ``.osm_xy`` (x/y).
        num_points: centerline points per lanelet.
        lenient: skip lanelets with dangling references (and nodes with bad coordinates, later
            duplicates of an id) instead of raising.
        report: optional :class:`LoadReport`: gets the file, the lanelet count, one
            ``skipped`` entry per lanelet (or node) left out, ``{"element": "relation 20",
            "file": ..., "reason": ...}``, and one ``chained`` entry per lanelet with a side
            chained from several ways, ``{"element": "relation 20", "file": ..., "left":
            {"ways": [101, 102], "bound_id": 9001}}`` (ways in the driving direction; the
            bound id is the synthetic one of the lane graph), counted in
            ``lanelets_chained``.

    Returns:
        The lane graph: lanelets in file order, positions [m] in the map's local frame.

    Raises:
        DataError: not XML / not an OSM document, unknown suffix, a bad id, or (strict mode) a
            dangling reference, a bad coordinate or a duplicate id, naming the file, the
            element and the field.
    """
    path = Path(path)
    fmt = map_format(path)
    rep = LoadReport()
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        line = e.position[0] if getattr(e, "position", None) else None
        raise DataError(f"not a valid XML file: {e}", file=path,
                        row=f"line {line}" if line else None, field="xml") from None
    except (LookupError, ValueError) as e:  # an unknown encoding in the XML declaration
        raise DataError(f"not a valid XML file: {' '.join(str(e).split())[:200]}", file=path,
                        row="line 1", field="xml") from None
    except OSError as e:
        raise DataError(f"cannot read map: {e.strerror or e}", file=path) from None
    if root.tag != "osm":
        raise DataError(f"root element is <{root.tag}>, expected <osm>", file=path,
                        row="line 1", field="xml")

    xy = fmt == "osm_xy"
    node_ids: list[int] = []
    ca: list[float] = []
    cb: list[float] = []
    ways: dict[int, tuple[list[int], dict]] = {}
    lanelet_rels: list[tuple[int, list[tuple[str, str, str]], dict]] = []
    bad_nodes: dict[int, str] = {}
    metric: list[bool] = []  # node given as x/y (always in .osm_xy; a fallback in .osm)
    seen_nodes: set[int] = set()
    seen_rels: dict[int, bool] = {}  # relation id -> is a lanelet
    dups: list[tuple[str, int]] = []  # (tag, id) of each later duplicate, in file order

    def duplicate(tag: str, eid: int) -> None:
        if not lenient:
            lines = _element_lines(path, {(tag, eid)}).get((tag, eid), [])
            raise DataError(f"{_duplicate(tag, eid, lines)}: ids must be unique", file=path,
                            row=f"{tag} {eid}", field="id")
        dups.append((tag, eid))

    for el in root:
        tag = el.tag
        if tag == "node":
            nid = _int_attr(el, "id", path, "node")
            if nid in seen_nodes:
                duplicate("node", nid)
                continue
            seen_nodes.add(nid)
            if xy and el.get("x") is not None:
                names = ("x", "y")
            elif el.get("lat") is not None or not (el.get("x") is not None):
                names = ("lat", "lon")
            else:
                names = ("x", "y")
            vals = []
            for nm in names:
                f, reason = _coordinate(el.get(nm), nm)
                if f is None:
                    if not lenient:
                        raise DataError(f"node has a {reason}", file=path, row=f"node {nid}",
                                        field=nm)
                    bad_nodes[nid] = reason
                    break
                vals.append(f)
            if len(vals) == 2:
                node_ids.append(nid)
                ca.append(vals[0])
                cb.append(vals[1])
                metric.append(names == ("x", "y"))
        elif tag == "way":
            wid = _int_attr(el, "id", path, "way")
            nds = []
            tags = {}
            for ch in el:
                if ch.tag == "nd":
                    nds.append(_int_attr(ch, "ref", path, f"way {wid}"))
                elif ch.tag == "tag":
                    tags[ch.get("k")] = ch.get("v")
            if wid in ways:
                duplicate("way", wid)
                continue
            ways[wid] = (nds, tags)
        elif tag == "relation":
            rid = _int_attr(el, "id", path, "relation")
            members = []
            tags = {}
            for ch in el:
                if ch.tag == "member":
                    members.append((ch.get("type"), ch.get("ref"), ch.get("role")))
                elif ch.tag == "tag":
                    tags[ch.get("k")] = ch.get("v")
            is_lanelet = tags.get("type") == "lanelet"
            if rid in seen_rels:
                # relations that are not lanelets are not read: only a lanelet's id must be
                # unique among the relations
                if is_lanelet or seen_rels[rid]:
                    duplicate("relation", rid)
                continue
            seen_rels[rid] = is_lanelet
            if is_lanelet:
                lanelet_rels.append((rid, members, tags))
    for nid, reason in bad_nodes.items():
        rep.skip(f"node {nid}", path, reason)
    if dups:
        lines = _element_lines(path, set(dups))
        for tag, eid in dict.fromkeys(dups):
            rep.skip(f"{tag} {eid}", path, f"{_duplicate(tag, eid, lines.get((tag, eid), []))}: "
                     "the first one is kept, the later ones skipped")

    # project every node at once
    ca_a = np.asarray(ca, dtype=np.float64)
    cb_a = np.asarray(cb, dtype=np.float64)
    met = np.asarray(metric, dtype=bool)
    if met.all():
        px, py = ca_a, cb_a
    else:
        with np.errstate(all="ignore"):  # the poles: checked below
            px, py = latlon_to_local(ca_a, cb_a)
        px = np.where(met, ca_a, px)
        py = np.where(met, cb_a, py)
    coords = np.stack([px, py], axis=-1) if len(ca) else np.zeros((0, 2))
    unusable = ~np.isfinite(coords).all(axis=1) | (np.abs(coords) > 1e12).any(axis=1)
    if unusable.any():
        for i in np.flatnonzero(unusable).tolist():
            nid = node_ids[i]
            reason = "coordinates cannot be projected to a finite position (|x|, |y| <= 1e12 m)"
            if not lenient:
                raise DataError(f"node {reason}", file=path, row=f"node {nid}",
                                field="lat" if not met[i] else "x")
            bad_nodes[nid] = reason
            rep.skip(f"node {nid}", path, reason)
        keep = np.flatnonzero(~unusable)
        node_ids = [node_ids[i] for i in keep.tolist()]
        coords = coords[keep]
    node_index = {nid: i for i, nid in enumerate(node_ids)}

    ids, lefts, rights, lids, rids, subtypes = [], [], [], [], [], []
    ends = []  # (left start, left end, right start, right end) node ids after alignment
    inv = []  # (left, right): runs against its way (its chain's canonical order) after alignment
    bound_types: dict[int, tuple[str, str]] = {}
    way_cache: dict[int, np.ndarray] = {}
    chain_cache: dict[tuple[int, ...], _Chain | str] = {}
    chain_ids: dict[tuple[int, ...], int] = {}  # canonical way sequence -> synthetic bound id
    way_lengths: dict[int, float] = {}
    new_id = None
    pre = []  # per lanelet, per side: (start node, end node, reversed vs canonical) before align
    chained = []  # per lanelet: {role: chain} of its chained sides

    def skip(rid: int, reason: str) -> None:
        rep.skip(f"relation {rid}", path, reason)

    def way_points(wid: int) -> np.ndarray:
        if wid not in way_cache:
            way_cache[wid] = coords[[node_index[n] for n in ways[wid][0]]]
        return way_cache[wid]

    for rid, members, tags in lanelet_rels:
        by_role: dict[str, list[str]] = {"left": [], "right": []}
        for mtype, ref, role in members:
            if role in by_role and mtype == "way":
                by_role[role].append(ref)
        problem = None
        for role in ("left", "right"):
            if not by_role[role]:
                problem = (f"lanelet has no {role} bound (a way with role {role!r} is needed, "
                           "or several that meet end to end)")
                break
        if problem:
            skip(rid, problem)
            continue
        refs: dict[str, list[int]] = {"left": [], "right": []}
        for role in ("left", "right"):
            for ref in by_role[role]:
                try:
                    wid = int(ref)
                except (TypeError, ValueError):
                    problem = (role, f"member ref {ref!r} is not an id")
                    break
                if wid not in ways:
                    problem = (role, f"{role} bound refers to way {wid}, which is not in "
                               "the file")
                    break
                refs[role].append(wid)
            if problem:
                break
        if problem:
            if not lenient:
                raise DataError(problem[1], file=path, row=f"relation {rid}", field=problem[0])
            skip(rid, problem[1])
            continue
        right_set = set(refs["right"])
        in_both = [w for w in refs["left"] if w in right_set]
        if in_both:
            skip(rid, f"way {in_both[0]} is both the left and the right bound"
                 if len(refs["left"]) == len(refs["right"]) == 1 else
                 f"way {in_both[0]} is in both the left and the right bound")
            continue
        pts: dict[str, np.ndarray] = {}
        side: dict[str, tuple[int, int, bool]] = {}
        chains: dict[str, _Chain] = {}
        for role in ("left", "right"):
            for wid in refs[role]:
                nds = ways[wid][0]
                missing = [n for n in nds if n not in node_index]
                if missing:
                    why = (f"refers to node {missing[0]}, which is "
                           f"{'not usable (' + bad_nodes[missing[0]] + ')' if missing[0] in bad_nodes else 'not in the file'}"
                           f" (way {wid} is {'the' if len(refs[role]) == 1 else 'in the'} "
                           f"{role} bound of lanelet {rid})")
                    if not lenient:
                        raise DataError(why, file=path, row=f"way {wid}", field="nd")
                    problem = f"{role} bound way {wid} {why.split(' (way')[0]}"
                    break
                if len(nds) < 2:
                    problem = f"{role} bound way {wid} has {len(nds)} node(s) (at least 2 needed)"
                    break
            if problem:
                break
            if len(refs[role]) == 1:
                wid = refs[role][0]
                nds = ways[wid][0]
                pts[role] = way_points(wid)
                side[role] = (nds[0], nds[-1], False)
                continue
            key = tuple(refs[role])
            if key not in chain_cache:
                chain_cache[key] = _chain_ways(list(key), [ways[w][0] for w in key],
                                               [way_points(w) for w in key])
            chain = chain_cache[key]
            if isinstance(chain, str):
                problem = (f"lanelet has {len(key)} {role} bounds (ways {_ids_text(list(key))}) "
                           f"that {chain}")
                break
            # as lanelet2 assembles a boundary from several ways: the first member as drawn
            flip = not dict(chain.ways)[key[0]]
            pts[role] = chain.points[::-1] if flip else chain.points
            a, b = chain.nodes[0], chain.nodes[-1]
            side[role] = (b, a, True) if flip else (a, b, False)
            chains[role] = chain
        if problem:
            skip(rid, problem)
            continue
        ids.append(rid)
        lefts.append(pts["left"])
        rights.append(pts["right"])
        subtypes.append(tags.get("subtype", "") or "")
        pre.append((side["left"], side["right"]))
        chained.append(chains)
        for role, out in (("left", lids), ("right", rids)):
            if role not in chains:
                wid = refs[role][0]
                t = ways[wid][1]
                bound_types[wid] = (t.get("type", "") or "", t.get("subtype", "") or "")
                out.append(wid)
                continue
            chain = chains[role]
            seq = tuple(w for w, _ in chain.ways)
            if seq not in chain_ids:
                if new_id is None:
                    new_id = _next_free_id(set(seen_nodes) | set(ways) | set(seen_rels))
                chain_ids[seq] = new_id()
                for w in seq:
                    if w not in way_lengths:
                        d = np.diff(way_points(w), axis=0)
                        way_lengths[w] = float(np.hypot(d[:, 0], d[:, 1]).sum())
                bound_types[chain_ids[seq]] = _chain_types(chain, ways, way_lengths)
            out.append(chain_ids[seq])

    # align all bounds at once (lanelet2's geometry::align), then take the end node ids
    if ids:
        inv_l_a, inv_r_a = _align_batch(lefts, rights)
    else:
        inv_l_a = inv_r_a = np.zeros(0, dtype=bool)
    for i in range(len(ids)):
        (ls, le, lflip), (rs, re_, rflip) = pre[i]
        il, ir = bool(inv_l_a[i]), bool(inv_r_a[i])
        lefts[i] = np.ascontiguousarray(lefts[i][::-1]) if il else lefts[i]
        rights[i] = np.ascontiguousarray(rights[i][::-1]) if ir else rights[i]
        ends_l = (le, ls) if il else (ls, le)
        ends_r = (re_, rs) if ir else (rs, re_)
        ends.append((ends_l[0], ends_l[1], ends_r[0], ends_r[1]))
        inv.append((il != lflip, ir != rflip))
        if chained[i]:
            entry = {"element": f"relation {ids[i]}", "file": str(path)}
            for role, against, bid in (("left", inv[i][0], lids[i]),
                                       ("right", inv[i][1], rids[i])):
                if role in chained[i]:
                    seq = [w for w, _ in chained[i][role].ways]
                    entry[role] = {"ways": seq[::-1] if against else seq, "bound_id": int(bid)}
            rep.chained.append(entry)

    m = len(ids)
    # successors by point identity
    starts: dict[tuple[int, int], list[int]] = {}
    for i, (ls, _, rs, _) in enumerate(ends):
        starts.setdefault((ls, rs), []).append(i)
    succ = []
    for i, (_, le, _, re_) in enumerate(ends):
        for j in starts.get((le, re_), ()):
            if j != i:
                succ.append((i, j))
    # left neighbours: i's left bound is j's right bound, same direction
    by_right: dict[tuple[int, bool], list[int]] = {}
    for j in range(m):
        by_right.setdefault((rids[j], inv[j][1]), []).append(j)
    left_n = []
    for i in range(m):
        for j in by_right.get((lids[i], inv[i][0]), ()):
            if j != i:
                left_n.append((i, j))

    def pairs(p):
        a = np.asarray(sorted(p), dtype=np.int64).reshape(-1, 2)
        return np.ascontiguousarray(a)

    centerlines = lanelet_centerlines(lefts, rights, num_points)
    left_pairs = pairs(left_n)
    graph = LaneGraph(
        ids=np.asarray(ids, dtype=np.int64),
        centerlines=centerlines,
        left_bounds=tuple(lefts),
        right_bounds=tuple(rights),
        left_bound_ids=np.asarray(lids, dtype=np.int64),
        right_bound_ids=np.asarray(rids, dtype=np.int64),
        subtypes=np.asarray(subtypes, dtype=str) if m else np.zeros(0, dtype="<U16"),
        successors=pairs(succ),
        left_neighbours=left_pairs,
        right_neighbours=pairs([(j, i) for i, j in left_pairs.tolist()]),
        bound_types=bound_types,
    )
    rep.add_file(path)
    rep.maps.append(str(path))
    rep.lanelets += m
    rep.lanelets_chained += len(rep.chained)
    if rep.skipped:
        rep.warn(f"{path}: skipped {len(rep.skipped)} map primitive(s): "
                 + ", ".join(s["element"] for s in rep.skipped[:20])
                 + (" ..." if len(rep.skipped) > 20 else ""))
    if report is not None:
        report.merge(rep)
    return graph


# --------------------------------------------------------------------------------------------
# writer


class _UnionFind:
    """Union-find whose representative is the earliest added element."""

    def __init__(self) -> None:
        self.parent: dict = {}
        self._order: dict = {}

    def add(self, a) -> None:
        if a not in self.parent:
            self.parent[a] = a
            self._order[a] = len(self._order)

    def find(self, a):
        p = self.parent
        root = a
        while p[root] != root:
            root = p[root]
        while p[a] != root:
            p[a], a = root, p[a]
        return root

    def union(self, a, b) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra == rb:
            return
        # the earlier-registered slot stays the representative (deterministic coordinates)
        if self._order[ra] <= self._order[rb]:
            self.parent[rb] = ra
        else:
            self.parent[ra] = rb


def _same(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= tol))


def write_osm(lanes: LaneGraph, path: str | Path, *, format: str | None = None) -> None:  # noqa: A002
    """Write a lane graph as a lanelet2 map.

    Args:
        lanes: the graph. Bounds with the same id (``left_bound_ids``/``right_bound_ids``) and
            the same points (either direction) become one way; ids < 0 or ids whose points
            disagree get fresh way ids. A left/right neighbour pair whose shared bound has two
            different ids but the same points is written as one way, so the neighbour relation
            survives; a pair whose bounds differ cannot be expressed in lanelet2 (a warning is
            issued). Each successor pair ``(i, j)`` shares the nodes where i ends and j starts
            (j's start takes i's end coordinates). A bound that :func:`read_osm` chained from
            several ways is one polyline with one (synthetic) id here, and is written as one
            way with that id.
        path: output file.
        format: ``"osm"`` (nodes with ``lat``/``lon``: inverse UTM from origin (0, 0), 11
            decimals, about 1 micrometre) or ``"osm_xy"`` (nodes with metric ``x``/``y``, 6
            decimals); ``None`` picks it from the suffix.

    Lanelet relations carry ``type=lanelet``, ``subtype`` (``road`` if empty),
    ``location=urban``, ``one_way=yes``, ``region=de``; ways carry the line ``type``/``subtype``
    of ``lanes.bound_types`` (default ``line_thin`` ``dashed`` for a bound shared by two
    lanelets, ``line_thin`` ``solid`` otherwise).
    """
    path = Path(path)
    fmt = format if format is not None else map_format(path)
    if fmt not in ("osm", "osm_xy"):
        raise ConfigError(f"format must be 'osm' or 'osm_xy', got {fmt!r}")
    m = lanes.num_lanelets
    lanelet_ids = [int(i) for i in lanes.ids.tolist()]
    if len(set(lanelet_ids)) != m:
        raise DataError("duplicate lanelet ids", file=path, field="ids")
    bounds = {}
    for i in range(m):
        bounds[(i, 0)] = np.asarray(lanes.left_bounds[i], dtype=np.float64)
        bounds[(i, 1)] = np.asarray(lanes.right_bounds[i], dtype=np.float64)
        for side in (0, 1):
            if len(bounds[(i, side)]) < 2:
                raise DataError(
                    "a bound needs at least 2 points", file=path,
                    row=f"lanelet {lanelet_ids[i]}", field="left_bounds" if side == 0
                    else "right_bounds",
                )
    bid = {}
    for i in range(m):
        bid[(i, 0)] = int(lanes.left_bound_ids[i])
        bid[(i, 1)] = int(lanes.right_bound_ids[i])
    taken = set(lanelet_ids) | {v for v in bid.values() if v >= 0}
    next_id = [max(taken, default=0) + 1]

    def fresh() -> int:
        v = next_id[0]
        next_id[0] += 1
        return v

    # neighbour pairs share one way when their bounds agree
    for i, j in lanes.left_neighbours.tolist():
        a, b = (i, 0), (j, 1)
        if bid[a] == bid[b] and bid[a] >= 0:
            continue
        if _same(bounds[a], bounds[b], 1e-6):
            if bid[a] < 0:
                bid[a] = bid[b] if bid[b] >= 0 else fresh()
            bid[b] = bid[a]
        else:
            warnings.warn(
                f"lanelets {lanelet_ids[i]} and {lanelet_ids[j]}: left/right neighbours whose "
                "shared bound differs cannot be written as lanelet2 neighbours",
                stacklevel=2,
            )
    # one way per (id, points); slot -> (way id, reversed?)
    way_pts: dict[int, np.ndarray] = {}
    way_order: list[int] = []
    slot_way: dict[tuple[int, int], tuple[int, bool]] = {}
    lanelet_set = set(lanelet_ids)
    for i in range(m):
        for side in (0, 1):
            s = (i, side)
            pts = bounds[s]
            wid = bid[s]
            if wid in lanelet_set:
                wid = -1  # a way may not reuse a lanelet's id
            rev = False
            if wid >= 0 and wid in way_pts:
                ref = way_pts[wid]
                if _same(ref, pts, 1e-6):
                    rev = False
                elif _same(ref, pts[::-1], 1e-6):
                    rev = True
                else:
                    wid = -1
            if wid < 0:
                wid = fresh()
            if wid not in way_pts:
                way_pts[wid] = pts
                way_order.append(wid)
            slot_way[s] = (wid, rev)
    # nodes: one slot per way point; successor junctions are merged
    uf = _UnionFind()
    for wid in way_order:
        for k in range(len(way_pts[wid])):
            uf.add((wid, k))

    def end_slot(i: int, side: int, at_end: bool):
        wid, rev = slot_way[(i, side)]
        n = len(way_pts[wid])
        k = (n - 1 if at_end else 0) if not rev else (0 if at_end else n - 1)
        return (wid, k)

    for i, j in lanes.successors.tolist():
        if i == j:
            continue
        for side in (0, 1):
            uf.union(end_slot(i, side, True), end_slot(j, side, False))
    node_id: dict = {}
    node_xy: list[np.ndarray] = []
    node_list: list[int] = []
    way_nodes: dict[int, list[int]] = {}
    for wid in way_order:
        nds = []
        for k in range(len(way_pts[wid])):
            r = uf.find((wid, k))
            if r not in node_id:
                node_id[r] = fresh()
                node_list.append(node_id[r])
                node_xy.append(way_pts[r[0]][r[1]])
            nds.append(node_id[r])
        way_nodes[wid] = nds
    xy = np.asarray(node_xy, dtype=np.float64).reshape(-1, 2)
    # way tags
    users: dict[int, int] = {}
    for wid, _ in slot_way.values():
        users[wid] = users.get(wid, 0) + 1
    out = ['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6" generator="thomas-env">']
    if fmt == "osm":
        lat, lon = local_to_latlon(xy[:, 0], xy[:, 1])
        for nid, a, b in zip(node_list, fixed_all(lat.tolist(), 11), fixed_all(lon.tolist(), 11),
                             strict=True):
            out.append(f'  <node id="{nid}" visible="true" version="1" lat="{a}" lon="{b}" />')
    else:
        for nid, a, b in zip(node_list, fixed_all(xy[:, 0].tolist(), 6),
                             fixed_all(xy[:, 1].tolist(), 6), strict=True):
            out.append(f'  <node id="{nid}" visible="true" version="1" x="{a}" y="{b}" />')
    bt = lanes.bound_types or {}
    for wid in way_order:
        out.append(f'  <way id="{wid}" visible="true" version="1">')
        out.extend(f'    <nd ref="{n}" />' for n in way_nodes[wid])
        typ, sub = bt.get(wid, ("line_thin", "dashed" if users.get(wid, 0) > 1 else "solid"))
        if sub:
            out.append(f'    <tag k="subtype" v="{_esc(sub)}" />')
        if typ:
            out.append(f'    <tag k="type" v="{_esc(typ)}" />')
        out.append("  </way>")
    for i in range(m):
        lw, rw = slot_way[(i, 0)][0], slot_way[(i, 1)][0]
        sub = str(lanes.subtypes[i]) if len(lanes.subtypes) > i and str(lanes.subtypes[i]) \
            else "road"
        out.append(f'  <relation id="{lanelet_ids[i]}" visible="true" version="1">')
        out.append(f'    <member type="way" ref="{lw}" role="left" />')
        out.append(f'    <member type="way" ref="{rw}" role="right" />')
        out.append('    <tag k="location" v="urban" />')
        out.append('    <tag k="one_way" v="yes" />')
        out.append('    <tag k="region" v="de" />')
        out.append(f'    <tag k="subtype" v="{_esc(sub)}" />')
        out.append('    <tag k="type" v="lanelet" />')
        out.append("  </relation>")
    out.append("</osm>")
    path.write_text("\n".join(out) + "\n", encoding="utf-8")


def _esc(s: str) -> str:
    return (str(s).replace("&", "&amp;").replace('"', "&quot;").replace("<", "&lt;")
            .replace(">", "&gt;"))
