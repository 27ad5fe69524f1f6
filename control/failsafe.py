"""The vehicle's own failsafe: what a quadrotor flies when its agent has fallen silent.

Level attitude, a descent at ``descent`` m/s from the current height, motors off once on the
ground. It reuses the altitude and attitude backstepping (eq. 12-13) with default gains;
``simd`` hands it to its physics (``Physics(failsafe=...)``), which calls it per vehicle.
"""

from __future__ import annotations

from collections.abc import Sequence

from fleetform.control.backstepping import Gains, altitude_thrust, attitude_torques
from fleetform.control.vehicle import PH, PS, TH, VZ, R, VehicleParams, Z


class LevelDescent:
    """u = failsafe(state, landed): level, descend, cut the motors on the ground."""

    def __init__(self, params: VehicleParams | None = None, gains: Gains | None = None,
                 descent: float = 0.5, control_hz: float = 100.0) -> None:
        self.params = params or VehicleParams()
        self.gains = gains or Gains()
        self.descent = descent
        self.dt = 1.0 / control_hz

    def __call__(self, s: Sequence[float], landed: bool) -> tuple[float, float, float, float]:
        if landed:
            return (0.0, 0.0, 0.0, 0.0)
        # track a reference that descends from the current height (never below ground)
        z_d = max(s[Z] - self.descent * self.dt, -0.2)
        u1 = altitude_thrust(z_d, -self.descent, 0.0, s[Z], s[VZ], s[PH], s[TH], self.gains,
                             self.params)
        u2, u3, u4 = attitude_torques((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), s[PH:PS + 1],
                                      s[PH + 3:R + 1], self.gains, self.params)
        return (u1, u2, u3, u4)
