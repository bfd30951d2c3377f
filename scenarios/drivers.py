"""The generator's IDM + MOBIL driver (see :mod:`scenarios.highway`, "Determinism")."""

from __future__ import annotations

from highway_env.vehicle.behavior import IDMVehicle


class Driver(IDMVehicle):
    """highway-env's IDM + MOBIL vehicle with its parameters pinned (see :mod:`scenarios.highway`).

    The values are highway-env 1.12's ``IDMVehicle`` defaults; scenarios override them per
    vehicle (``ScenarioConfig.idm``) as instance attributes.
    """

    ACC_MAX = 6.0  # [m/s2]
    COMFORT_ACC_MAX = 3.0  # [m/s2]
    COMFORT_ACC_MIN = -5.0  # [m/s2]
    DISTANCE_WANTED = 5.0 + IDMVehicle.LENGTH  # [m]
    TIME_WANTED = 1.5  # [s]
    DELTA = 4.0
    DELTA_RANGE = [3.5, 4.5]
    POLITENESS = 0.0
    LANE_CHANGE_MIN_ACC_GAIN = 0.2  # [m/s2]
    LANE_CHANGE_MAX_BRAKING_IMPOSED = 2.0  # [m/s2]
    LANE_CHANGE_DELAY = 1.0  # [s]

    def step(self, dt: float) -> None:
        """highway-env's step, except that the speed never goes below zero: highway-env's IDM
        lets a vehicle stopped too close behind another one (or yielding) roll backwards,
        which drivers in traffic do not do."""
        super().step(dt)
        if self.speed < 0.0:
            self.speed = 0.0
