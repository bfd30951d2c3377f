"""Randomised road layouts for the realistic data set (see :class:`scenarios.config.Geometry`).

The roundabout, merge and highway maps are drawn through the config options highway-env's
"generic" environments already have (ring radius, lane counts, section lengths). Its
intersection is fixed (4 m lanes, 9 m corners, legs at right angles), so
:class:`SkewedIntersectionEnv` rebuilds it with the same nodes, priorities and speed limits
for any lane width, corner radius and leg angles; the turns and the straight crossings are
:class:`ConnectorLane` curves (cubic Bezier, tangent to both legs), because a circular arc
joins two legs only when they meet at a right angle. Everything here is in highway-env's
frame (y down); the exporter flips it.
"""

from __future__ import annotations

import bisect
import math

import numpy as np
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.road.lane import AbstractLane, LineType, StraightLane
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import RoadNetwork

#: spacing of a connector's samples [m] (the chord's sagitta at a 5 m radius is 6 mm)
CONNECTOR_STEP = 0.5
#: a leg's lanes start at least this factor times the geometric minimum from the centre, so
#: neighbouring legs never overlap
LEG_CLEARANCE = 1.2


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class ConnectorLane(AbstractLane):
    """A lane along a cubic Bezier curve from ``start`` (heading ``start_heading``) to ``end``
    (heading ``end_heading``), tangent to both: a near-circular arc when the two ends are
    placed symmetrically, a straight segment when they are aligned.

    The curve is sampled every :data:`CONNECTOR_STEP` metres of arc length; positions and
    headings are interpolated between samples and extended straight beyond both ends, as
    highway-env's lanes are. Units: m and rad, highway-env's frame.
    """

    def __init__(self, start, start_heading: float, end, end_heading: float, *,
                 width: float = AbstractLane.DEFAULT_WIDTH, line_types=None,
                 forbidden: bool = False, speed_limit: float = 20.0, priority: int = 0) -> None:
        p0 = np.asarray(start, dtype=float)
        p3 = np.asarray(end, dtype=float)
        chord = float(np.hypot(*(p3 - p0)))
        turn = abs(_wrap(end_heading - start_heading))
        # control distance of a circular arc of this turning angle, as a share of its chord
        share = 1.0 / 3.0 if turn < 1e-6 else (2.0 / 3.0) * math.tan(turn / 4) / math.sin(turn / 2)
        c = share * chord
        d0 = np.array([math.cos(start_heading), math.sin(start_heading)])
        d1 = np.array([math.cos(end_heading), math.sin(end_heading)])
        p1, p2 = p0 + c * d0, p3 - c * d1
        t = np.linspace(0.0, 1.0, max(16, int(math.ceil(4 * chord / CONNECTOR_STEP))))[:, None]
        dense = ((1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t ** 2 * p2
                 + t ** 3 * p3)
        s_dense = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(dense, axis=0).T))])
        n = max(2, int(math.ceil(s_dense[-1] / CONNECTOR_STEP)) + 1)
        s = np.linspace(0.0, s_dense[-1], n)
        pts = np.stack([np.interp(s, s_dense, dense[:, 0]), np.interp(s, s_dense, dense[:, 1])],
                       axis=1)
        seg = np.diff(pts, axis=0)
        seg_len = np.hypot(*seg.T)
        self._pts = pts
        self._s = np.concatenate([[0.0], np.cumsum(seg_len)])
        self._dir = seg / seg_len[:, None]
        yaw = np.unwrap(np.arctan2(self._dir[:, 1], self._dir[:, 0]))
        # heading at the samples: the ends' own tangents, segment headings averaged between
        self._yaw = np.concatenate([[start_heading], 0.5 * (yaw[:-1] + yaw[1:]), [yaw[-1]]])
        self._yaw[-1] = self._yaw[-2] + _wrap(end_heading - self._yaw[-2])
        self.length = float(self._s[-1])
        self._sl = self._s.tolist()
        self._xl = pts[:, 0].tolist()
        self._yl = pts[:, 1].tolist()
        self._hl = self._yaw.tolist()
        self._dl = [tuple(v) for v in self._dir.tolist()]
        self.width = float(width)
        self.line_types = line_types or [LineType.STRIPED, LineType.STRIPED]
        self.forbidden = forbidden
        self.speed_limit = speed_limit
        self.priority = priority
        self.start_heading = float(start_heading)
        self.end_heading = float(end_heading)

    def _at(self, longitudinal: float) -> tuple[float, float, float]:
        """(x, y, heading) on the curve at ``longitudinal``, straight beyond both ends."""
        s = self._sl
        if longitudinal <= 0.0:
            h = self.start_heading
            return (self._xl[0] + longitudinal * math.cos(h),
                    self._yl[0] + longitudinal * math.sin(h), h)
        if longitudinal >= self.length:
            h, e = self.end_heading, longitudinal - self.length
            return self._xl[-1] + e * math.cos(h), self._yl[-1] + e * math.sin(h), h
        i = bisect.bisect_right(s, longitudinal) - 1
        f = (longitudinal - s[i]) / (s[i + 1] - s[i])
        return (self._xl[i] + f * (self._xl[i + 1] - self._xl[i]),
                self._yl[i] + f * (self._yl[i + 1] - self._yl[i]),
                self._hl[i] + f * (self._hl[i + 1] - self._hl[i]))

    def heading_at(self, longitudinal: float) -> float:
        return self._at(longitudinal)[2]

    def position(self, longitudinal: float, lateral: float) -> np.ndarray:
        x, y, h = self._at(longitudinal)
        return np.array([x - lateral * math.sin(h), y + lateral * math.cos(h)])

    def local_coordinates(self, position: np.ndarray) -> tuple[float, float]:
        """(longitudinal, lateral) of the nearest point of the curve (or of its straight
        extension beyond an end): the nearest sample, the nearer of its segments, then two
        Newton steps on the interpolated curve."""
        x, y = float(position[0]), float(position[1])
        i = int(((self._pts[:, 0] - x) ** 2 + (self._pts[:, 1] - y) ** 2).argmin())
        n = len(self._sl)
        if i == 0 or i == n - 1:  # beyond an end: along that end's own tangent
            h = self.start_heading if i == 0 else self.end_heading
            dx, dy = math.cos(h), math.sin(h)
            rx, ry = x - self._xl[i], y - self._yl[i]
            along = rx * dx + ry * dy
            if (i == 0 and along < 0.0) or (i == n - 1 and along > 0.0):
                return self._sl[i] + along, dx * ry - dy * rx
        best = None
        for k in (i - 1, i):
            if not 0 <= k <= n - 2:
                continue
            dx, dy = self._dl[k]
            rx, ry = x - self._xl[k], y - self._yl[k]
            t = min(max(rx * dx + ry * dy, 0.0), self._sl[k + 1] - self._sl[k])
            fx, fy = rx - t * dx, ry - t * dy
            d2 = fx * fx + fy * fy
            if best is None or d2 < best[0]:
                best = (d2, self._sl[k] + t)
        # refine on the interpolated curve, whose normals position() offsets along
        lon = best[1]
        for _ in range(2):
            px, py, h = self._at(lon)
            dx, dy = math.cos(h), math.sin(h)
            lon = min(max(lon + (x - px) * dx + (y - py) * dy, 0.0), self.length)
        px, py, h = self._at(lon)
        return lon, math.cos(h) * (y - py) - math.sin(h) * (x - px)

    def width_at(self, longitudinal: float) -> float:
        return self.width


def leg_frame(angle_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(u, right, left)`` of a leg at ``angle_deg``: its outward direction and the unit
    vectors to the side of its inbound lane (``right``) and of its outbound lane (``left``)."""
    a = math.radians(angle_deg)
    u = np.array([math.cos(a), math.sin(a)])
    return u, np.array([u[1], -u[0]]), np.array([-u[1], u[0]])


def _turn_radii(d: float, lane_width: float, leg_angles) -> list[float]:
    """Radii of the circles through each turn's two ends, tangent to the inbound leg [m]
    (the radius a :class:`ConnectorLane` approximates), for setback ``d``."""
    frames = [leg_frame(a) for a in leg_angles]
    out = []
    for k, (uk, right_k, _) in enumerate(frames):
        p = d * uk + 0.5 * lane_width * right_k
        for j in ((k - 1) % 4, (k + 1) % 4):
            uj, _, left_j = frames[j]
            q = d * uj + 0.5 * lane_width * left_j
            turn = abs(_wrap(math.atan2(uj[1], uj[0]) - math.atan2(-uk[1], -uk[0])))
            if turn > math.radians(5.0):
                out.append(float(np.hypot(*(q - p))) / (2.0 * math.sin(turn / 2.0)))
    return out


def setback(lane_width: float, corner_radius: float, leg_angles) -> float:
    """How far from the centre every leg's lanes end [m]: the corner radius plus half a lane,
    as highway-env's intersection; further out where two legs meet at a sharp angle, until
    neighbouring legs no longer overlap and no turn is tighter than ``corner_radius`` (the
    drivers' steering cannot follow tighter turns and swings into the next leg's stop line)."""
    a = sorted(float(x) % 360.0 for x in leg_angles)
    gaps = [(a[(i + 1) % len(a)] - a[i]) % 360.0 for i in range(len(a))]
    sharpest = math.radians(min(gaps))
    d = max(corner_radius + lane_width / 2.0,
            lane_width / math.tan(sharpest / 2.0) * LEG_CLEARANCE)
    while min(_turn_radii(d, lane_width, leg_angles)) < corner_radius - 1e-6:
        d += 0.25
    return d


class SkewedIntersectionEnv(IntersectionEnv):
    """highway-env's ``intersection-v0`` with its layout in the config: ``lane_width`` [m],
    ``corner_radius`` [m] (right turns) and ``leg_angles`` (the four legs' outward directions
    [deg], highway-env's ``(90, 180, 270, 360)``; legs 1 and 3 are the priority road).

    The nodes (``o``/``ir``/``il`` + leg), priorities (3 for the priority road's straight
    lanes and right turns, 1 for the others', one less for left turns), speed limits (10 m/s)
    and the 100 m access length are highway-env's, so its traffic, spawns and
    right-of-way regulation run unchanged.
    """

    ACCESS_LENGTH = 100.0  # [m]

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update(lane_width=AbstractLane.DEFAULT_WIDTH, corner_radius=9.0,
                   leg_angles=(90.0, 180.0, 270.0, 360.0))
        return cfg

    def _make_road(self) -> None:
        w = float(self.config["lane_width"])
        angles = tuple(float(a) for a in self.config["leg_angles"])
        d = setback(w, float(self.config["corner_radius"]), angles)
        n, c, s = LineType.NONE, LineType.CONTINUOUS, LineType.STRIPED
        net = RoadNetwork()
        frames = [leg_frame(a) for a in angles]
        speed = 10.0
        for k in range(4):
            u, right, _ = frames[k]
            priority = 3 if k % 2 else 1
            end = d * u + 0.5 * w * right
            start = (d + self.ACCESS_LENGTH) * u + 0.5 * w * right
            net.add_lane(f"o{k}", f"ir{k}", StraightLane(
                start, end, width=w, line_types=[s, c], priority=priority, speed_limit=speed))
            heading_in = math.atan2(-u[1], -u[0])
            for j, lines, prio in (((k - 1) % 4, [n, c], priority),
                                   ((k + 1) % 4, [n, n], priority - 1),
                                   ((k + 2) % 4, [s, n], priority)):
                uj, _, left_j = frames[j]
                target = d * uj + 0.5 * w * left_j
                net.add_lane(f"ir{k}", f"il{j}", ConnectorLane(
                    end, heading_in, target, math.atan2(uj[1], uj[0]), width=w,
                    line_types=lines, priority=prio, speed_limit=speed))
        for k in range(4):
            u, _, left = frames[k]
            priority = 1 if k % 2 else 3  # highway-env gives an exit its next leg's priority
            start = d * u + 0.5 * w * left
            end = (d + self.ACCESS_LENGTH) * u + 0.5 * w * left
            net.add_lane(f"il{k}", f"o{k}", StraightLane(
                start, end, width=w, line_types=[n, c], priority=priority, speed_limit=speed))
        self.road = RegulatedRoad(
            network=net, np_random=self.np_random,
            record_history=self.config["show_trajectories"],
            neighbour_vehicles_connected_lanes=self.config["neighbour_vehicles_connected_lanes"],
        )


__all__ = ["ConnectorLane", "SkewedIntersectionEnv", "leg_frame", "setback"]
