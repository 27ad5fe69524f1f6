"""Vehicle parameters of the paper's model (eq. 3), as plain data.

Kept apart from the compiled kernel (simd/model.py) so agents, which need the parameters
for their control law, do not load numba (memory per agent process)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import msgspec

if TYPE_CHECKING:
    import numpy as np

STATE_SIZE = 12
X, Y, Z, VX, VY, VZ, PH, TH, PS, P, Q, R = range(STATE_SIZE)


class VehicleParams(msgspec.Struct, frozen=True, kw_only=True):
    """The paper's parameter table (section V), SI units."""

    m: float = 0.5
    g: float = 9.81
    omega: float = 0.01  # rotor speed term Omega
    a_ph: float = 0.001  # (Iy - Iz) / Ix
    a_th: float = 0.01  # (Iz - Ix) / Iy
    a_ps: float = 0.001  # (Ix - Iy) / Iz
    b_x: float = 0.001  # Ir / Ix
    b_y: float = 0.001  # Ir / Iy
    l_ix: float = 0.15  # l / Ix
    l_iy: float = 0.15  # l / Iy
    l_iz: float = 0.15  # l / Iz

    def as_array(self) -> np.ndarray:
        import numpy as np  # only the simulator needs arrays

        return np.array([self.m, self.g, self.omega, self.a_ph, self.a_th, self.a_ps,
                         self.b_x, self.b_y, self.l_ix, self.l_iy, self.l_iz])
