"""Reference trajectories (section IV-B) and the reference samples the controllers read."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ReferenceSample"]


@dataclass(frozen=True)
class ReferenceSample:
    """The reference robot at one instant (section III-A, eq. 18 and 29-31, 37).

    Attributes
    ----------
    t : float            s
    X_r, Y_r : float     m, inertial position
    psi_r : float        rad, heading (not wrapped)
    u_r, v_r : float     m/s, body-fixed velocities of the reference robot
    omega_r : float      rad/s, yaw rate
    V_r : float          m/s, ``sqrt(u_r^2 + v_r^2)`` (erratum: the paper prints dotted u_r, v_r)
    dV_r : float         m/s^2
    psibar_r : float     rad, four-quadrant angle of ``(u_r, v_r)`` (erratum: pi when u_r < 0)
    dpsibar_r : float    rad/s
    domega_r : float     rad/s^2
    """

    t: float
    X_r: float
    Y_r: float
    psi_r: float
    u_r: float
    v_r: float
    omega_r: float
    V_r: float
    dV_r: float
    psibar_r: float
    dpsibar_r: float
    domega_r: float

    @property
    def pose(self) -> np.ndarray:
        """``(X_r, Y_r, psi_r)``."""
        return np.array([self.X_r, self.Y_r, self.psi_r])

    def controller_tuple(self) -> tuple[float, float, float, float, float, float]:
        """``(V_r, dV_r, psibar_r, dpsibar_r, omega_r, domega_r)``, the ``reference`` argument of
        :meth:`fishlab.control.Backstepping.nominal_inputs`."""
        return (self.V_r, self.dV_r, self.psibar_r, self.dpsibar_r, self.omega_r, self.domega_r)
