"""Geometry of the messages' poses, defined once for every reader.

`sole_tilt`: the angle between the sole's z axis and world z, from the sole's orientation as
``/sim/foot_pose`` carries it (quaternion ``x, y, z, w``). The z-z element of the rotation
matrix of a unit quaternion is ``1 - 2 (x² + y²)``, so the tilt is its arc cosine; the
simulator reads the same element off PyBullet's rotation matrix.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["sole_tilt"]


def sole_tilt(quaternions_xyzw: ArrayLike) -> np.ndarray:
    """Tilt [rad] of one quaternion (shape (4,): a 0-d array) or of many ((N, 4): shape (N,)),
    each normalized first."""
    q = np.asarray(quaternions_xyzw, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    r22 = 1.0 - 2.0 * (q[..., 0] ** 2 + q[..., 1] ** 2)
    return np.arccos(np.clip(r22, -1.0, 1.0))
