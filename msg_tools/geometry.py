"""Geometry of the messages' poses and wrenches, defined once for every reader and writer.

`zmp_from_wrench`: the ZMP (centre of pressure) of a ground-reaction wrench on the foot at the
sole origin, ``[fx, fy, fz, mx, my, mz]`` [N, N·m]: ``x = -my / fz``, ``y = mx / fz`` [m] in
the sole frame. The controller's measured ZMP, the offline loop's logs and the simulator's
observation all use this one.

`sole_tilt`: the angle between the sole's z axis and world z, from the sole's orientation as
``/sim/foot_pose`` carries it (quaternion ``x, y, z, w``). The z-z element of the rotation
matrix of a unit quaternion is ``1 - 2 (x² + y²)``, so the tilt is its arc cosine (of
``1 - 2 (x² + y²) / |q|²`` for a quaternion not quite of unit length); the simulator reads the
same element off PyBullet's rotation matrix. `sole_tilt_of` is the same formula for one
quaternion in plain floats, for a 1 kHz loop (0.5 µs against 15-60 µs for the array form).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["sole_tilt", "sole_tilt_of", "zmp_from_wrench"]

_FZ, _MX, _MY = 2, 3, 4


def zmp_from_wrench(wrench: np.ndarray, min_normal_force: float) -> np.ndarray | None:
    """ZMP of a ground-reaction wrench.

    Args:
        wrench: ``[fx, fy, fz, mx, my, mz]`` (6,) [N, N·m] on the foot at the sole origin.
        min_normal_force: below this fz [N] (or if the wrench is not finite) there is no ZMP.

    Returns:
        ``[x, y]`` (2,) [m] in the sole frame, or ``None``.
    """
    fz = float(wrench[_FZ])
    mx = float(wrench[_MX])
    my = float(wrench[_MY])
    if not (fz >= min_normal_force and math.isfinite(mx) and math.isfinite(my)):
        return None  # also catches fz = NaN
    return np.array([-my / fz, mx / fz])


def sole_tilt(quaternions_xyzw: ArrayLike) -> np.ndarray:
    """Tilt [rad] of one quaternion (shape (4,): a 0-d array) or of many ((N, 4): shape (N,)),
    each normalized first."""
    q = np.asarray(quaternions_xyzw, dtype=float)
    x2, y2 = q[..., 0] ** 2, q[..., 1] ** 2
    r22 = 1.0 - 2.0 * (x2 + y2) / (x2 + y2 + q[..., 2] ** 2 + q[..., 3] ** 2)
    return np.arccos(np.clip(r22, -1.0, 1.0))


def sole_tilt_of(x: float, y: float, z: float, w: float) -> float:
    """Tilt [rad] of one quaternion ``x, y, z, w`` (normalized first), as `sole_tilt`; NaN for
    a zero or non-finite quaternion."""
    x2, y2 = x * x, y * y
    r22 = 1.0 - 2.0 * (x2 + y2) / (x2 + y2 + z * z + w * w) if (x or y or z or w) else math.nan
    return math.acos(min(max(r22, -1.0), 1.0)) if math.isfinite(r22) else math.nan
