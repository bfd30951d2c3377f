"""Nominal footprints for agents whose data carry no size (Argoverse 2 gives none).

Used by the Argoverse 2 reader (:func:`thomas_env.data.av2.read_av2_scenario`) and by the
real-traffic check's windows (:func:`thomas_env.data.windows.sliding_windows`), so that collision
metrics, rewards and pictures see cars rather than the 0.5 m footprint of unsized agents.
Pedestrians, bicycles and unknown objects stay unsized.
"""

from __future__ import annotations

import dataclasses

import numpy as np

#: type -> (length, width) [m] given to unsized agents of that type
NOMINAL_SIZES = {
    "car": (4.5, 1.9),
    "truck": (8.0, 2.5),
    "bus": (12.0, 2.6),
    "motorcycle": (2.2, 0.9),
    "static": (4.5, 1.9),  # Argoverse 2 "static": parked vehicles and obstacles
}


def with_nominal_sizes(agents):
    """``agents`` (:class:`~thomas_env.datatypes.Agents`) with the unsized ones of a
    :data:`NOMINAL_SIZES` type given that footprint [m] and ``size_valid`` True."""
    size = np.asarray([NOMINAL_SIZES.get(str(t), (0.0, 0.0)) for t in agents.types],
                      dtype=np.float64).reshape(-1, 2)
    fill = ~agents.size_valid & (size[:, 0] > 0)
    if not fill.any():
        return agents
    return dataclasses.replace(
        agents, length=np.where(fill, size[:, 0], agents.length),
        width=np.where(fill, size[:, 1], agents.width), size_valid=agents.size_valid | fill)
