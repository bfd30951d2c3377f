"""lanelet2 maps: UTM projection, the shared test map, bound alignment, relations, round trips."""

from __future__ import annotations

import numpy as np
import pytest

from thomas_env.data import LoadReport
from thomas_env.data.osm import align_bounds, read_osm, signed_distance, write_osm
from thomas_env.data.utm import UtmProjector, latlon_to_local, local_to_latlon, utm_zone
from thomas_env.datatypes import LaneGraph
from thomas_env.geometry.frames import centerline_from_bounds
from thomas_env.testing.synthetic import straight_lanes

# -- UTM ---------------------------------------------------------------------------------


def test_utm_known_values():
    # origin (0, 0): easting of lon 0 in zone 31 (central meridian 3 E) is 166021.443 m
    from thomas_env.data.utm import latlon_to_utm

    e, n = latlon_to_utm(0.0, 0.0, 31)
    assert e == pytest.approx(166021.4431, abs=1e-3) and n == 0.0
    # 1 degree of latitude on the central meridian: 110574.39 m * k0 (WGS84 meridian arc)
    _, n = latlon_to_utm(1.0, 3.0, 31)
    assert n == pytest.approx(110574.389 * 0.9996, abs=0.01)
    assert utm_zone(0.0, 0.0) == 31 and utm_zone(60.0, 5.0) == 32 and utm_zone(78.0, 10.0) == 33
    x, y = latlon_to_local(0.0, 0.0)
    assert x == 0.0 and y == 0.0


def test_utm_inverse_round_trip():
    rng = np.random.default_rng(0)
    x = rng.uniform(-5000, 5000, 1000)
    y = rng.uniform(-5000, 5000, 1000)
    lat, lon = local_to_latlon(x, y)
    x2, y2 = latlon_to_local(lat, lon)
    assert np.abs(x2 - x).max() < 1e-6 and np.abs(y2 - y).max() < 1e-6
    p = UtmProjector(48.0, 8.0)
    a, b = p.reverse(*p.forward(48.01, 8.02))
    assert a == pytest.approx(48.01, abs=1e-12) and b == pytest.approx(8.02, abs=1e-12)


def test_utm_agrees_with_lanelet2():
    lanelet2 = pytest.importorskip("lanelet2", reason="lanelet2 not installed")
    from lanelet2.core import GPSPoint
    from lanelet2.projection import UtmProjector as L2Utm

    proj = L2Utm(lanelet2.io.Origin(0, 0))
    rng = np.random.default_rng(1)
    # INTERACTION maps lie within a few km of (0, 0); also test far from it, same zone frame
    lat = np.concatenate([rng.uniform(-0.05, 0.05, 300), rng.uniform(-50, 50, 100)])
    lon = np.concatenate([rng.uniform(-0.05, 0.05, 300), rng.uniform(-1, 7, 100)])
    ref = np.array([[proj.forward(GPSPoint(a, b, 0)).x, proj.forward(GPSPoint(a, b, 0)).y]
                    for a, b in zip(lat.tolist(), lon.tolist(), strict=True)])
    x, y = latlon_to_local(lat, lon)
    assert np.abs(ref[:, 0] - x).max() < 1e-6  # well under 1 cm
    assert np.abs(ref[:, 1] - y).max() < 1e-6


# -- the shared test map -----------------------------------------------------------------


def test_shared_map_known_answer(interaction_map):
    rep = LoadReport()
    g = read_osm(interaction_map, report=rep)
    assert g.ids.tolist() == [20, 21]
    assert rep.lanelets == 2 and rep.skipped == [] and rep.maps == [str(interaction_map)]
    # the test map is drawn on a 1 m grid: ways 10 (y=1), 11 (y=4), 12 (y=7) from x=1 to 101
    np.testing.assert_allclose(g.left_bounds[0], [[1, 4], [101, 4]], atol=1e-5)
    np.testing.assert_allclose(g.right_bounds[0], [[1, 1], [101, 1]], atol=1e-5)
    # lanelet 21 has way 11 (y=4) on its left and 12 (y=7) on its right: it runs towards -x,
    # so both bounds are reversed on load
    np.testing.assert_allclose(g.left_bounds[1], [[101, 4], [1, 4]], atol=1e-5)
    np.testing.assert_allclose(g.right_bounds[1], [[101, 7], [1, 7]], atol=1e-5)
    assert g.left_bound_ids.tolist() == [11, 11] and g.right_bound_ids.tolist() == [10, 12]
    # 20 and 21 share way 11 but run opposite ways: no neighbours, no successors
    assert g.successors.shape == (0, 2) and g.left_neighbours.shape == (0, 2)
    assert g.subtypes.tolist() == ["road", "road"]
    assert g.bound_types[11] == ("line_thin", "dashed") and g.bound_types[10][0] == "road_border"
    assert g.centerlines.shape == (2, 10, 2)
    np.testing.assert_allclose(g.centerlines[0, :, 1], 2.5, atol=1e-5)
    np.testing.assert_allclose(g.centerlines[1, [0, -1], 0], [101, 1], atol=1e-5)
    g.validate()


# -- alignment ---------------------------------------------------------------------------


def test_signed_distance_side():
    ls = np.array([[0.0, 0.0], [10.0, 0.0]])
    assert signed_distance(ls, np.array([5.0, 2.0])) == pytest.approx(2.0)
    assert signed_distance(ls, np.array([5.0, -3.0])) == pytest.approx(-3.0)
    # convex corner: the point beyond the vertex is on the left of the bent line
    bent = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    assert signed_distance(bent, np.array([11.0, -1.0])) < 0
    assert signed_distance(bent, np.array([9.0, 1.0])) > 0


@pytest.mark.parametrize("flip_left, flip_right", [(False, False), (True, False), (False, True),
                                                   (True, True)])
def test_align_reverses_backward_bounds(flip_left, flip_right):
    left = np.array([[0.0, 3.0], [5.0, 3.2], [10.0, 3.0]])
    right = np.array([[0.0, 0.0], [5.0, 0.1], [10.0, 0.0]])
    ll = left[::-1] if flip_left else left
    rr = right[::-1] if flip_right else right
    assert align_bounds(ll, rr) == (flip_left, flip_right)


# -- relations ---------------------------------------------------------------------------


def test_successors_need_shared_nodes(tmp_path):
    # two consecutive lanelets whose end/start points coincide but are different nodes
    nodes = "".join(f'<node id="{i}" x="{x}" y="{y}" />' for i, (x, y) in enumerate(
        [(0, 0), (10, 0), (0, 3), (10, 3), (10, 0), (20, 0), (10, 3), (20, 3), (20, 0), (30, 0),
         (30, 3)], start=1))
    ways = ('<way id="101"><nd ref="1" /><nd ref="2" /></way>'
            '<way id="102"><nd ref="3" /><nd ref="4" /></way>'
            '<way id="103"><nd ref="5" /><nd ref="6" /></way>'
            '<way id="104"><nd ref="7" /><nd ref="8" /></way>'
            '<way id="105"><nd ref="6" /><nd ref="10" /></way>'
            '<way id="106"><nd ref="8" /><nd ref="11" /></way>')

    def rel(i, left, right):
        return (f'<relation id="{i}"><member type="way" ref="{left}" role="left" />'
                f'<member type="way" ref="{right}" role="right" />'
                '<tag k="type" v="lanelet" /></relation>')

    p = tmp_path / "m.osm_xy"
    p.write_text(f'<osm>{nodes}{ways}{rel(1, 102, 101)}{rel(2, 104, 103)}{rel(3, 106, 105)}</osm>')
    g = read_osm(p)
    # 1 -> 2: same coordinates, different nodes: no successor; 2 -> 3 share nodes 6 and 8
    assert g.successors.tolist() == [[1, 2]]
    np.testing.assert_allclose(g.left_bounds[2], [[20, 3], [30, 3]])


def _two_way_road() -> LaneGraph:
    """Two lanes per direction on a curved road, two segments long.

    Forward lanes f0 (right) and f1 share bound 501; backward lanes b0, b1 run the other way;
    f1 and b1 share the centre line 502, each reading it in its own direction.
    """
    u = np.linspace(0.0, 60.0, 13)
    base = np.stack([u, 8.0 * np.sin(u / 30.0)], -1)
    tang = np.gradient(base, axis=0)
    nrm = np.stack([-tang[:, 1], tang[:, 0]], -1) / np.hypot(*tang.T)[:, None]

    def line(off, sl):
        return base[sl] + nrm[sl] * off

    ids, lefts, rights, lids, rids, succ = [], [], [], [], [], []
    halves = [slice(0, 7), slice(6, 13)]
    for h, sl in enumerate(halves):
        # forward: right bound at -7, -3.5; left at -3.5, 0
        for k, (r_off, l_off) in enumerate([(-7.0, -3.5), (-3.5, 0.0)]):
            ids.append(10 + 10 * h + k)
            rights.append(line(r_off, sl))
            lefts.append(line(l_off, sl))
            rids.append(500 + k + 10 * h)
            lids.append(501 + k + 10 * h)
        # backward (runs towards -x): bounds reversed, left bound on +y side... mirrored
        for k, (r_off, l_off) in enumerate([(7.0, 3.5), (3.5, 0.0)]):
            ids.append(12 + 10 * h + k)
            rights.append(line(r_off, sl)[::-1])
            lefts.append(line(l_off, sl)[::-1])
            rids.append(600 + k + 10 * h if k == 0 else 601 + 10 * h)
            lids.append(601 + 10 * h if k == 0 else 502 + 10 * h)
    # forward second half follows first; backward first half follows second
    idx = {v: i for i, v in enumerate(ids)}
    succ = [(idx[10], idx[20]), (idx[11], idx[21]), (idx[22], idx[12]), (idx[23], idx[13])]
    left_n = [(idx[10], idx[11]), (idx[20], idx[21]), (idx[12], idx[13]), (idx[22], idx[23])]
    e = lambda p: np.asarray(sorted(p), dtype=np.int64).reshape(-1, 2)  # noqa: E731
    return LaneGraph(
        ids=np.asarray(ids, dtype=np.int64),
        centerlines=np.stack([centerline_from_bounds(a, b, 10)
                              for a, b in zip(lefts, rights, strict=True)]),
        left_bounds=tuple(lefts), right_bounds=tuple(rights),
        left_bound_ids=np.asarray(lids, dtype=np.int64),
        right_bound_ids=np.asarray(rids, dtype=np.int64),
        subtypes=np.asarray(["road"] * len(ids)),
        successors=e(succ), left_neighbours=e(left_n),
        right_neighbours=e([(j, i) for i, j in left_n]),
    )


def assert_same_graph(a: LaneGraph, b: LaneGraph, tol=1e-3):
    assert a.ids.tolist() == b.ids.tolist()
    for x, y in zip(a.left_bounds + a.right_bounds, b.left_bounds + b.right_bounds, strict=True):
        assert x.shape == y.shape
        assert np.abs(x - y).max() < tol
    assert a.left_bound_ids.tolist() == b.left_bound_ids.tolist()
    assert a.right_bound_ids.tolist() == b.right_bound_ids.tolist()
    for name in ("successors", "left_neighbours", "right_neighbours"):
        assert sorted(getattr(a, name).tolist()) == sorted(getattr(b, name).tolist()), name
    assert a.subtypes.tolist() == b.subtypes.tolist()
    np.testing.assert_allclose(a.centerlines, b.centerlines, atol=tol)


@pytest.mark.parametrize("suffix", [".osm", ".osm_xy"])
@pytest.mark.parametrize("make", [straight_lanes, _two_way_road])
def test_write_read_round_trip(tmp_path, suffix, make):
    g = make()
    p = tmp_path / f"map{suffix}"
    write_osm(g, p)
    back = read_osm(p)
    assert_same_graph(g, back)
    # writing what was read gives the same bytes
    q = tmp_path / f"again{suffix}"
    write_osm(back, q)
    assert q.read_bytes() == p.read_bytes()


def test_shared_bounds_and_junctions_written_once(tmp_path):
    g = _two_way_road()
    p = tmp_path / "m.osm"
    write_osm(g, p)
    text = p.read_text()
    distinct = set(g.left_bound_ids.tolist()) | set(g.right_bound_ids.tolist())
    assert text.count("<way ") == len(distinct)
    # 13-point centre lines split in halves of 7 points sharing the middle point: the
    # successor junctions share nodes, so points = 5 lines * 13 per line (6 + 7)
    assert text.count("<node ") == 5 * 13


def test_writer_fills_missing_bound_ids_and_keeps_neighbours(tmp_path):
    g = straight_lanes(num_lanes=2, segments=2)
    from dataclasses import replace

    g2 = replace(g, left_bound_ids=np.full(4, -1), right_bound_ids=np.full(4, -1))
    p = tmp_path / "m.osm"
    write_osm(g2, p)
    back = read_osm(p)
    assert sorted(back.left_neighbours.tolist()) == sorted(g.left_neighbours.tolist())
    assert sorted(back.successors.tolist()) == sorted(g.successors.tolist())
    # the shared middle line is one way
    assert back.left_bound_ids[0] == back.right_bound_ids[2]
    assert (back.left_bound_ids >= 0).all()


def test_shared_map_round_trip(tmp_path, interaction_map):
    g = read_osm(interaction_map)
    p = tmp_path / "m.osm"
    write_osm(g, p)
    back = read_osm(p)
    assert_same_graph(g, back, tol=1e-6)
    assert back.bound_types == g.bound_types
