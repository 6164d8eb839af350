"""Linear-algebra checks shared by the projection tests."""

from __future__ import annotations

import numpy as np


def null_space(W: np.ndarray) -> np.ndarray:
    """An orthonormal basis of the null space of ``W`` (columns), rank from the SVD."""
    _, s, vt = np.linalg.svd(W)
    rank = int((s > 1e-9 * s.max()).sum())
    return vt[rank:].T


def well_conditioned(W: np.ndarray) -> bool:
    """``W`` is far from rank-deficient and not vanishing (property tests draw only such)."""
    s = np.linalg.svd(W, compute_uv=False)
    return s.min() > 1e-3 * s.max() and s.max() > 1e-3


def random_leg_case(seed: int) -> tuple:
    """A random state of the paper's leg and a random commanded acceleration on it, from
    ``seed``: ``(model, polygon, zmap, qdd, zmp)`` with ``model`` updated at q (half the joint
    range), q̇ ~ N(0, 1), the paper's support polygon, the ZMP map (minimum normal force 1 N),
    qdd ~ N(0, 30²) [rad/s²] and its model ZMP (None if the normal force is too low)."""
    from apc_controller.model import LegModel
    from apc_controller.polygon import SupportPolygon
    from apc_controller.zmp import ZmpMap

    model = LegModel()
    polygon = SupportPolygon.from_bounds(-0.05, 0.10, -0.05, 0.05)
    rng = np.random.default_rng(seed)
    model.update(rng.uniform(model.lower_limits, model.upper_limits) * 0.5, rng.normal(size=5))
    zmap = ZmpMap(*model.ground_reaction_affine(), min_normal_force=1.0)
    qdd = rng.normal(scale=30.0, size=5)
    return model, polygon, zmap, qdd, zmap.zmp(qdd)
