"""Shared checks of the calibrator's structured accumulations against the
generic Schur complement (used by the per-axis mask and sample-weight tests)."""

import numpy as np
import pytest

from imuarray.calibration._schur import Accumulator
from imuarray.calibration.problem import dynamic_blocks


def generic(prm, x, data, layout, seg):
    """The generic Schur accumulation of ``data`` at ``(prm, x)``, score
    blocks ``seg``; returns the finished sums and the per-sample blocks."""
    blk = dynamic_blocks(prm, x, data, slice(None), full=layout.full)
    acc = Accumulator(layout, n_score_blocks=seg.max() + 1)
    acc.add(blk, seg)
    return acc.finish(), blk


def assert_same(ours, ref):
    """Reduced matrix, right-hand side and scores to 1e-12 of their scale, cost to 1e-12."""
    np.testing.assert_allclose(ours.S, ref.S, rtol=0, atol=1e-12 * np.abs(ref.S).max())
    np.testing.assert_allclose(ours.rhs, ref.rhs, rtol=0, atol=1e-12 * np.abs(ref.rhs).max())
    np.testing.assert_allclose(ours.scores, ref.scores, rtol=0,
                               atol=1e-12 * np.abs(ref.scores).max())
    assert ours.cost == pytest.approx(ref.cost, rel=1e-12)
