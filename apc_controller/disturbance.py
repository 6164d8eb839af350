"""The disturbance estimate: what the measured foot wrench says the model does not know.

The ZMP-plane of the paper knows nothing of a push. Each step the model predicted the ground
reaction of the step before; the measured foot wrench of observation k is the contact force of
step k-1 (docs/DESIGN.md, ``loop.py``), so the two can be compared one step late::

    d_k = w_measured(k) - (A_{k-1} q̈_{k-1} + b_{k-1})
    d̂_k = d̂_{k-1} + α (d_k - d̂_{k-1}),   α = 1 - exp(-2π f_c h),  h = t_k - t_{k-1}

(a first-order low-pass at the cutoff f_c, exact for a step input: after t the estimate has
covered ``1 - exp(-2π f_c t)`` of it). The controller adds d̂ to ``b`` of the affine ground
reaction, so the ZMP map, the ZMP-planes and the QP see it.

Which q̈_{k-1} (``reference``):

- ``'commanded'``: the acceleration the model predicts for the torques applied on step k-1 (the
  controller's own prediction, the one its ZMP-planes are written in). d is then the error of
  the model's foot-wrench prediction *as a function of the command*, which is what the
  ZMP-plane needs: a push also changes the accelerations the torques produce, and that part
  shows up in d too.
- ``'measured'``: ``(v_k - v_{k-1}) / h``, exact in PyBullet (its velocity update is
  ``v_k = v_{k-1} + h q̈_{k-1}``). d is then the external wrench itself, moved to the sole
  (for a push F at r: ``-(F, r × F)``). Added to b it double counts: the ZMP map is evaluated
  at commanded accelerations, which do not include the push's effect on the motion (measured:
  the model ZMP then misses the contact ZMP by centimetres during a push, see the tests).

The estimate is held (not updated) on steps without a usable measurement (no contact:
``fz < min_normal_force``; missing or non-finite wrench) and reset to zero on :meth:`reset`, when
time goes backwards or stands still, and after a gap longer than ``max_gap``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ESTIMATE_REFERENCES", "DisturbanceEstimator"]

#: Names of the acceleration the prediction uses (``apc.estimate_reference``).
ESTIMATE_REFERENCES: tuple[str, ...] = ("commanded", "measured")


class DisturbanceEstimator:
    """Low-pass estimate of the foot-wrench prediction error d̂ (6,) [N, N·m], sole frame.

    Use, once per control step and in this order::

        d_hat = est.update(t, v, wrench)      # uses the step remembered last time
        ...                                   # ZMP map with b + d_hat, command, torques
        est.remember(t, v, A, b, qdd)         # this step's model, for the next update

    Args:
        n: number of joints.
        cutoff_hz: f_c [Hz] (> 0).
        reference: ``'commanded'`` or ``'measured'`` (module docstring).
        min_normal_force: a measured fz below this [N] is no contact: hold the estimate.
        max_gap: a step longer than this [s] resets the estimate (a time jump).

    Raises:
        ValueError: a bad argument.
    """

    def __init__(
        self,
        n: int,
        cutoff_hz: float,
        reference: str = "commanded",
        min_normal_force: float = 1.0,
        max_gap: float = 0.02,
    ) -> None:
        if not (math.isfinite(cutoff_hz) and cutoff_hz > 0.0):
            raise ValueError(f"cutoff_hz={cutoff_hz} must be > 0")
        if reference not in ESTIMATE_REFERENCES:
            raise ValueError(f"reference={reference!r} must be one of {list(ESTIMATE_REFERENCES)}")
        if not max_gap > 0.0:
            raise ValueError(f"max_gap={max_gap} must be > 0")
        self.n = int(n)
        self.cutoff_hz = float(cutoff_hz)
        self.reference = reference
        self.min_normal_force = float(min_normal_force)
        self.max_gap = float(max_gap)
        self._estimate = np.zeros(6)
        self._raw = np.zeros(6)
        self._prediction = np.zeros(6)
        self._A = np.zeros((6, self.n))
        self._b = np.zeros(6)
        self._v = np.zeros(self.n)
        self._qdd = np.zeros(self.n)
        self._t = math.nan
        self._have_previous = False
        self._view = self._estimate.view()
        self._view.flags.writeable = False
        self.updates = 0  #: filter updates since construction
        self.resets = 0  #: resets (explicit or time jumps) since construction
        self._last_h = math.nan
        self._alpha = 0.0

    @property
    def estimate(self) -> np.ndarray:
        """d̂ (6,) [N, N·m], read-only view (valid until the next update)."""
        return self._view

    @property
    def raw(self) -> np.ndarray:
        """The last unfiltered d (6,) (a copy)."""
        return self._raw.copy()

    def set_cutoff(self, cutoff_hz: float) -> None:
        """Change f_c [Hz] (> 0) keeping the estimate."""
        if not (math.isfinite(cutoff_hz) and cutoff_hz > 0.0):
            raise ValueError(f"cutoff_hz={cutoff_hz} must be > 0")
        self.cutoff_hz = float(cutoff_hz)
        self._last_h = math.nan

    def reset(self) -> None:
        """Estimate back to zero, previous step forgotten."""
        self._estimate[:] = 0.0
        self._raw[:] = 0.0
        self._have_previous = False
        self._t = math.nan
        self.resets += 1

    def forget(self) -> None:
        """Drop the remembered step (its torques were not the model's), keep the estimate."""
        self._have_previous = False

    def update(self, t: float, v: np.ndarray, wrench: np.ndarray | None) -> np.ndarray:
        """One filter step with observation ``t`` [s], ``v`` (n,) [rad/s], measured ``wrench`` (6,).

        Returns:
            d̂ (6,), read-only view.
        """
        if self._have_previous:
            h = t - self._t
            if not (h > 0.0 and h <= self.max_gap):  # NaN too
                self.reset()
                return self._view
            if wrench is None:
                return self._view
            fz = float(wrench[2])
            if not fz >= self.min_normal_force:
                return self._view
            if self.reference == "measured":
                np.subtract(v, self._v, out=self._qdd)
                self._qdd *= 1.0 / h
            np.matmul(self._A, self._qdd, out=self._prediction)
            self._prediction += self._b
            np.subtract(wrench, self._prediction, out=self._raw)
            if not math.isfinite(float(self._raw @ self._raw)):
                return self._view
            if h != self._last_h:
                self._last_h = h
                self._alpha = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * h)
            self._estimate += self._alpha * (self._raw - self._estimate)
            self.updates += 1
        return self._view

    def remember(
        self, t: float, v: np.ndarray, A: np.ndarray, b: np.ndarray, qdd: np.ndarray
    ) -> None:
        """Keep this step's model for the next :meth:`update` (copied into own buffers).

        Args:
            t: time [s]; v: (n,) [rad/s];
            A: (6, n), b: (6,): the model's ground reaction (without d̂);
            qdd: (n,) the acceleration the model predicts for the torques sent (used with
                ``reference='commanded'``).
        """
        self._t = float(t)
        np.copyto(self._v, v)
        np.copyto(self._A, A)
        np.copyto(self._b, b)
        np.copyto(self._qdd, qdd)
        self._have_previous = True
