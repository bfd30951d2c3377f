"""UTM projection (WGS84, Krüger series) as the INTERACTION tools and lanelet2 use it.

INTERACTION maps store nodes as latitude/longitude near (0, 0). The official convention (and
lanelet2's ``UtmProjector(Origin(0, 0))``) projects them with UTM, WGS84, in the zone of the
origin (zone 31 for lon 0, central meridian 3 deg E, k0 = 0.9996), then subtracts the origin's
own easting/northing, so that local ``x`` points east and ``y`` north, in metres.

This module implements the transverse Mercator projection with Krüger's series to order n^6
(Karney 2011, "Transverse Mercator with an accuracy of a few nanometers"), the same method
GeographicLib (behind lanelet2) uses, in plain numpy. Points outside the origin's zone stay in
the origin's zone (as lanelet2 does: it transfers them), and both hemispheres use the northern
convention (negative northing south of the equator), so the local frame is continuous.

Functions take and return numpy arrays (any shape) or floats; angles in degrees.
"""

from __future__ import annotations

import math

import numpy as np

#: WGS84 semi-major axis [m] and flattening.
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
#: UTM scale on the central meridian and false easting [m].
UTM_K0 = 0.9996
UTM_FALSE_EASTING = 500000.0

_N = WGS84_F / (2.0 - WGS84_F)
_E = math.sqrt(WGS84_F * (2.0 - WGS84_F))
# rectifying radius times k0 [m]
_KA = UTM_K0 * WGS84_A / (1.0 + _N) * (1.0 + _N**2 / 4.0 + _N**4 / 64.0 + _N**6 / 256.0)

_n = _N
_ALPHA = (
    _n / 2 - 2 * _n**2 / 3 + 5 * _n**3 / 16 + 41 * _n**4 / 180 - 127 * _n**5 / 288
    + 7891 * _n**6 / 37800,
    13 * _n**2 / 48 - 3 * _n**3 / 5 + 557 * _n**4 / 1440 + 281 * _n**5 / 630
    - 1983433 * _n**6 / 1935360,
    61 * _n**3 / 240 - 103 * _n**4 / 140 + 15061 * _n**5 / 26880 + 167603 * _n**6 / 181440,
    49561 * _n**4 / 161280 - 179 * _n**5 / 168 + 6601661 * _n**6 / 7257600,
    34729 * _n**5 / 80640 - 3418889 * _n**6 / 1995840,
    212378941 * _n**6 / 319334400,
)
_BETA = (
    _n / 2 - 2 * _n**2 / 3 + 37 * _n**3 / 96 - _n**4 / 360 - 81 * _n**5 / 512
    + 96199 * _n**6 / 604800,
    _n**2 / 48 + _n**3 / 15 - 437 * _n**4 / 1440 + 46 * _n**5 / 105 - 1118711 * _n**6 / 3870720,
    17 * _n**3 / 480 - 37 * _n**4 / 840 - 209 * _n**5 / 4480 + 5569 * _n**6 / 90720,
    4397 * _n**4 / 161280 - 11 * _n**5 / 504 - 830251 * _n**6 / 7257600,
    4583 * _n**5 / 161280 - 108847 * _n**6 / 3991680,
    20648693 * _n**6 / 638668800,
)


def utm_zone(lat: float, lon: float) -> int:
    """Standard UTM zone (1..60) of a point, with the Norway and Svalbard exceptions."""
    lon = ((lon + 180.0) % 360.0) - 180.0
    zone = int(math.floor((lon + 180.0) / 6.0)) + 1
    zone = min(zone, 60)
    if 56.0 <= lat < 64.0 and 3.0 <= lon < 12.0:
        return 32
    if 72.0 <= lat < 84.0 and 0.0 <= lon < 42.0:
        return 31 if lon < 9.0 else 33 if lon < 21.0 else 35 if lon < 33.0 else 37
    return zone


def central_meridian(zone: int) -> float:
    """Central meridian [deg] of UTM ``zone``."""
    return 6.0 * zone - 183.0


def latlon_to_utm(lat, lon, zone: int = 31):
    """Forward UTM: latitude/longitude [deg] to easting/northing [m] in ``zone``.

    Northing uses the northern-hemisphere convention everywhere (negative south of the
    equator); easting includes the 500 km false easting.

    Returns:
        (easting, northing) arrays of the broadcast shape of ``lat`` and ``lon``.
    """
    phi = np.radians(np.asarray(lat, dtype=np.float64))
    lam = np.radians(np.asarray(lon, dtype=np.float64) - central_meridian(zone))
    sphi = np.sin(phi)
    # conformal latitude: tau' = sinh(atanh(sin phi) - e atanh(e sin phi))
    tp = np.sinh(np.arctanh(sphi) - _E * np.arctanh(_E * sphi))
    xip = np.arctan2(tp, np.cos(lam))
    etap = np.arctanh(np.sin(lam) / np.sqrt(1.0 + tp * tp))
    xi = xip.copy()
    eta = etap.copy()
    for j, a in enumerate(_ALPHA, start=1):
        xi = xi + a * np.sin(2 * j * xip) * np.cosh(2 * j * etap)
        eta = eta + a * np.cos(2 * j * xip) * np.sinh(2 * j * etap)
    return UTM_FALSE_EASTING + _KA * eta, _KA * xi


def utm_to_latlon(easting, northing, zone: int = 31):
    """Inverse of :func:`latlon_to_utm`: easting/northing [m] to latitude/longitude [deg]."""
    xi = np.asarray(northing, dtype=np.float64) / _KA
    eta = (np.asarray(easting, dtype=np.float64) - UTM_FALSE_EASTING) / _KA
    xip = xi.copy()
    etap = eta.copy()
    for j, b in enumerate(_BETA, start=1):
        xip = xip - b * np.sin(2 * j * xi) * np.cosh(2 * j * eta)
        etap = etap - b * np.cos(2 * j * xi) * np.sinh(2 * j * eta)
    sh = np.sinh(etap)
    c = np.cos(xip)
    taup = np.sin(xip) / np.sqrt(sh * sh + c * c)
    lam = np.arctan2(sh, c)
    # Newton iteration for tau = tan(phi) from tau' (Karney 2011, eqs. 19-21)
    tau = taup.copy()
    e2m = 1.0 - _E * _E
    for _ in range(5):
        tau1 = np.sqrt(1.0 + tau * tau)
        sig = np.sinh(_E * np.arctanh(_E * tau / tau1))
        taupi = tau * np.sqrt(1.0 + sig * sig) - sig * tau1
        dtau = (taup - taupi) / np.sqrt(1.0 + taupi * taupi) * (1.0 + e2m * tau * tau) / (
            e2m * tau1
        )
        tau = tau + dtau
    lat = np.degrees(np.arctan(tau))
    lon = np.degrees(lam) + central_meridian(zone)
    return lat, lon


class UtmProjector:
    """Local metric frame of lanelet2's ``UtmProjector(Origin(lat0, lon0))``.

    ``x``/``y`` [m] are the UTM easting/northing in the origin's zone minus those of the
    origin. The INTERACTION convention is the default origin (0, 0), zone 31.
    """

    def __init__(self, lat0: float = 0.0, lon0: float = 0.0) -> None:
        self.lat0 = float(lat0)
        self.lon0 = float(lon0)
        self.zone = utm_zone(self.lat0, self.lon0)
        e0, n0 = latlon_to_utm(self.lat0, self.lon0, self.zone)
        self.e0 = float(e0)
        self.n0 = float(n0)

    def forward(self, lat, lon):
        """Latitude/longitude [deg] to local (x, y) [m]."""
        e, n = latlon_to_utm(lat, lon, self.zone)
        return e - self.e0, n - self.n0

    def reverse(self, x, y):
        """Local (x, y) [m] to latitude/longitude [deg]."""
        return utm_to_latlon(np.asarray(x, dtype=np.float64) + self.e0,
                             np.asarray(y, dtype=np.float64) + self.n0, self.zone)


#: The INTERACTION projector: origin (0, 0), zone 31.
INTERACTION_PROJECTOR = UtmProjector(0.0, 0.0)


def latlon_to_local(lat, lon):
    """INTERACTION convention: (lat, lon) [deg] to local (x, y) [m] from origin (0, 0)."""
    return INTERACTION_PROJECTOR.forward(lat, lon)


def local_to_latlon(x, y):
    """Inverse of :func:`latlon_to_local`."""
    return INTERACTION_PROJECTOR.reverse(x, y)
