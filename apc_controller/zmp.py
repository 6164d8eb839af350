"""The zero moment point: from a measured wrench, as a function of q̈ (Eq. 13), and ZMP-planes.

All in the sole frame (z up, origin on the ground under the ankle). A wrench is the ground
reaction acting on the foot at the sole origin, ``[fx, fy, fz, mx, my, mz]`` [N, N·m]; its ZMP
(centre of pressure) is ``x = -my / fz``, ``y = mx / fz``: `msg_tools.geometry.zmp_from_wrench`,
the one definition (the simulator's and the logs' too).

The ZMP-plane (Kondak 2003; the paper's Eq. 14 and 16): for the current (q, q̇) the wrench is
affine in q̈, ``w = A q̈ + b``. The ZMP lies on the line ``a·p = offset`` iff
``a_x (-my) + a_y mx - offset fz = 0`` (multiplied through by fz > 0), a plane ``W q̈ + w0 = 0``
in acceleration space.
"""

from __future__ import annotations

import numpy as np

from apc_controller.model import matvec_function

__all__ = [
    "ZmpMap",
    "ground_wrench_from_ankle_sensor",
]

_FZ, _MX, _MY = 2, 3, 4


class ZmpMap:
    """The model ZMP as a function of the joint accelerations, for one (q, q̇).

    Eq. 9-13: ``M_y = α0 + α·q̈``, ``R_z = β0 + β·q̈``, ``x = -M_y / R_z``, and likewise
    ``M_x = μ0 + μ·q̈``, ``y = M_x / R_z``.

    Args:
        A: (6, n) and
        b: (6,): the ground reaction ``w = A q̈ + b`` (e.g. :meth:`LegModel.ground_reaction_affine`).
        min_normal_force: below this normal force [N] the ZMP is undefined (``None``).

    The rows are copied; call :meth:`update` to refill them in place on the next step.
    """

    def __init__(self, A: np.ndarray, b: np.ndarray, min_normal_force: float = 1e-6) -> None:
        n = np.shape(A)[1]
        self.min_normal_force = float(min_normal_force)
        self._rows = np.zeros((3, n))  # R_z, M_y, M_x rows
        self.beta = self._rows[0]  # R_z row [N / (rad/s²)]
        self.alpha = self._rows[1]  # M_y row [N·m / (rad/s²)]
        self.mu = self._rows[2]  # M_x row
        self._matvec = matvec_function(n)
        self.beta0 = self.alpha0 = self.mu0 = 0.0
        self.update(A, b)

    def update(self, A: np.ndarray, b: np.ndarray) -> None:
        """Refill the map from a new (A, b) of the same size."""
        rows = self._rows
        rows[0] = A[_FZ]
        rows[1] = A[_MY]
        rows[2] = A[_MX]
        self.beta0 = float(b[_FZ])
        self.alpha0 = float(b[_MY])
        self.mu0 = float(b[_MX])

    def normal_force(self, qdd: np.ndarray) -> float:
        """R_z [N] for the acceleration ``qdd``."""
        return self.beta0 + float(self.beta @ qdd)

    def zmp(self, qdd: np.ndarray) -> np.ndarray | None:
        """ZMP ``[x, y]`` (2,) [m] of ``qdd`` (Eq. 13), or ``None`` if R_z < min_normal_force."""
        fz, my, mx = self._matvec(self._rows, qdd).tolist()
        fz += self.beta0
        if not fz >= self.min_normal_force:
            return None
        return np.array([-(self.alpha0 + my) / fz, (self.mu0 + mx) / fz])

    def edge_plane(self, normal_xy: np.ndarray, offset: float) -> tuple[np.ndarray, float]:
        """ZMP-plane of the line ``a·p = offset``: ``w·q̈ + w0 = 0`` iff the ZMP is on the line.

        Defined as ``w·q̈ + w0 = fz (a·p - offset)``, so for an outward normal ``a`` it is
        positive outside the edge (while fz > 0).

        Args:
            normal_xy: ``a`` (2,), the line's normal (need not be unit).
            offset: the line's offset [m] (times |a|).

        Returns:
            (w (n,), w0).
        """
        ax, ay = float(normal_xy[0]), float(normal_xy[1])
        offset = float(offset)
        w = ay * self.mu - ax * self.alpha - offset * self.beta
        w0 = ay * self.mu0 - ax * self.alpha0 - offset * self.beta0
        return w, w0

    def plane_x(self, x: float) -> tuple[np.ndarray, float]:
        """The paper's γ (Eq. 14): ``γ·q̈ + γ0 = 0`` iff x_ZMP = x; γ_i = α_i + x β_i."""
        x = float(x)
        return self.alpha + x * self.beta, self.alpha0 + x * self.beta0

    def plane_y(self, y: float) -> tuple[np.ndarray, float]:
        """The paper's η (Eq. 16): ``η·q̈ + η0 = 0`` iff y_ZMP = y; η_i = μ_i - y β_i."""
        y = float(y)
        return self.mu - y * self.beta, self.mu0 - y * self.beta0


def ground_wrench_from_ankle_sensor(
    ankle_wrench: np.ndarray,
    sensor_height: float,
    foot_mass: float,
    foot_com: np.ndarray,
    gravity: np.ndarray,
    sensor_rotation: np.ndarray | None = None,
    sensor_position: np.ndarray | None = None,
) -> np.ndarray:
    """The ground reaction on the foot from an ankle force/torque sensor.

    The sensor reads the wrench ``[F; N]`` the foot exerts on the leg, at a point A straight
    above the sole origin (``OA = [0, 0, sensor_height]``), in axes parallel to the sole (true
    while the foot is flat and the sensor frame does not turn with a joint; otherwise pass
    ``sensor_rotation``). The foot's equilibrium ``R + m_f g - F = 0`` and, about the sole
    origin O, ``n_R + c_f × m_f g - (N + OA × F) = 0`` give::

        R   = F - m_f g
        n_R = N + OA × F - c_f × m_f g

    Args:
        ankle_wrench: ``[Fx, Fy, Fz, Nx, Ny, Nz]`` (6,) [N, N·m] of the foot on the leg, at A.
        sensor_height: height of A above the sole [m].
        foot_mass: mass of the foot below the sensor [kg].
        foot_com: its centre of mass (3,) [m] in the sole frame.
        gravity: gravity vector (3,) [m/s²] in sole axes, e.g. ``[0, 0, -9.81]``.
        sensor_rotation: sensor axes in sole axes (3, 3) (e.g. the sensor frame turns with
            ankle roll); ``None`` = parallel.
        sensor_position: A in the sole frame (3,) [m], replacing ``(0, 0, sensor_height)``.

    Returns:
        ``[fx, fy, fz, mx, my, mz]`` (6,) of the ground reaction on the foot at the sole origin.
    """
    F = np.asarray(ankle_wrench[:3], dtype=float)
    N = np.asarray(ankle_wrench[3:6], dtype=float)
    if sensor_rotation is not None:
        F = sensor_rotation @ F
        N = sensor_rotation @ N
    weight = foot_mass * np.asarray(gravity, dtype=float)
    out = np.empty(6)
    out[:3] = F - weight
    if sensor_position is None:
        h = float(sensor_height)  # OA × F with OA = (0, 0, h): (-h Fy, h Fx, 0)
        out[3] = N[0] - h * F[1]
        out[4] = N[1] + h * F[0]
        out[5] = N[2]
    else:
        out[3:] = N + np.cross(np.asarray(sensor_position, dtype=float), F)
    out[3:] -= np.cross(np.asarray(foot_com, dtype=float), weight)
    return out
