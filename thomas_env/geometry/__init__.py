"""Pure array geometry: frames and angles, oriented-box SAT, INTERPRET circles, polygons."""

from thomas_env.geometry.frames import (
    centerline_from_bounds,
    from_frame,
    polyline_length,
    resample_polyline,
    rotate_vectors,
    rotation,
    to_frame,
    wrap_angle,
)

__all__ = [
    "centerline_from_bounds",
    "from_frame",
    "polyline_length",
    "resample_polyline",
    "rotate_vectors",
    "rotation",
    "to_frame",
    "wrap_angle",
]
