"""Per-sample misfit weights of the online self-calibrating filter
(:mod:`imuarray.fusion.online`): the readings of a moving sample misfit
Eq. 1 by an amount that grows with how fast the board turns, so each
sample's accelerometer and gyroscope rows are weighted by the inverse of
the misfit the samples before it showed in its cell of ``|ω|`` and
``|ω̇|``. Internal API of :mod:`imuarray.fusion`.

The batch calibrator weights its last pass the same way, with the misfit of
quantile cells at its final estimate (:mod:`imuarray.calibration.axis_points`);
a filter knows only the past, so its cells have fixed geometric edges and
their misfit is the mean of the samples so far, each at the estimate just
after it entered.

This module imports numpy.
"""

from __future__ import annotations

import copy

import numpy as np

__all__ = ["MisfitCells", "MisfitWarmup", "RATE_EDGES", "ACCELERATION_EDGES"]

#: rad/s: edges of the ``|ω|`` cells (a hand-held board turns at up to the
#: gyroscopes' 35 rad/s range)
RATE_EDGES = 0.25 * 2.0 ** (np.arange(15) / 2.0)
#: rad/s²: edges of the ``|ω̇|`` cells
ACCELERATION_EDGES = 2.0 * 2.0 ** (np.arange(24) / 2.0)


class MisfitCells:
    """Running misfit of the accelerometer and the gyroscope readings per
    cell of ``|ω|`` and ``|ω̇|``, in units of the white-noise variance.

    A cell with fewer than ``min_count`` samples takes the misfit of the
    smallest block of 2ᴸ × 2ᴸ cells around it that has them (the misfit
    varies smoothly with the motion), the mean over every cell at last.

    Parameters
    ----------
    min_count : int
    """

    def __init__(self, min_count=20):
        self.shape = (RATE_EDGES.size + 1, ACCELERATION_EDGES.size + 1)
        self.min_count = int(min_count)
        self.sums = np.zeros((2,) + self.shape)  # [accel, gyro] sums of the samples' misfit
        self.counts = np.zeros(self.shape)
        self._lookup = None  # (sums, counts) the weights come from while frozen

    def frozen_copy(self):
        """A table whose weights are this one's as it stands, gathering
        the samples to come afresh (a replay of the same samples)."""
        out = MisfitCells(self.min_count)
        out._lookup = (self.sums.copy(), self.counts.copy())
        return out

    def thaw(self):
        """Weights from the samples gathered since :meth:`frozen_copy`."""
        self._lookup = None

    def cell(self, w, dw):
        """The cell ``(i, j)`` of a motion with angular velocity ``w``
        (rad/s) and angular acceleration ``dw`` (rad/s²), shape (3,) each."""
        return (int(np.searchsorted(RATE_EDGES, float(np.linalg.norm(w)))),
                int(np.searchsorted(ACCELERATION_EDGES, float(np.linalg.norm(dw)))))

    def weights(self, c):
        """``(w_a, w_g)``: one over the cell's misfit, floored at the white
        noise (weight ≤ 1); 1 before any sample."""
        sums, counts = (self.sums, self.counts) if self._lookup is None else self._lookup
        i, j = c
        L = 0
        while True:
            i0, j0 = (i >> L) << L, (j >> L) << L
            cnt = counts[i0:i0 + (1 << L), j0:j0 + (1 << L)].sum()
            if cnt >= self.min_count or (1 << L) >= max(self.shape):
                break
            L += 1
        if cnt == 0:
            return 1.0, 1.0
        f = sums[:, i0:i0 + (1 << L), j0:j0 + (1 << L)].sum(axis=(1, 2)) / cnt
        f = np.maximum(f, 1.0)
        return 1.0 / f[0], 1.0 / f[1]

    def add(self, c, accel_misfit, gyro_misfit):
        """A sample of cell ``c`` with the mean squared whitened residual of
        its accelerometer and gyroscope readings."""
        if np.isfinite(accel_misfit) and np.isfinite(gyro_misfit):
            self.sums[(slice(None),) + c] += (accel_misfit, gyro_misfit)
            self.counts[c] += 1


class MisfitWarmup:
    """The filter's first buffered samples taken again with the misfit
    weights they taught, when the read-out timing does not replay them
    (a base class of the filter: it reads the buffer ``_t_buf``, the
    snapshot ``_t_snap`` of :class:`~imuarray.fusion._online_timed.OnlineTiming`
    and the table ``_cells``)."""

    def _replay_plain(self):
        """Back to the buffer's start; its samples again, weighted by the
        table they built (frozen for the pass); the timing off from then."""
        buf, snap = self._t_buf, self._t_snap
        explained = self.timing_explained
        cells = self._cells.frozen_copy()
        self.__dict__.update(copy.deepcopy(snap))
        self._cells = cells
        self._t_buf, self._t_snap = [], None
        self.timing_explained = explained
        self._t_state = "replay"
        res = None
        for ev in buf:
            if ev[0] == "pose":
                self.update_static(*ev[1:5], accel_scatter=ev[5], gyro_scatter=ev[6])
            else:
                res = self._update(*ev[1:6])
        self._cells.thaw()
        self._t_state = "off"
        return res
