"""Shared checks of the calibrator's structured accumulations against the
generic Schur complement (used by the per-axis mask and sample-weight tests)."""

import numpy as np
import pytest

from imuarray.calibration._schur import Accumulator
from imuarray.calibration.problem import dynamic_blocks, dynamic_residuals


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


def assert_step_same(sa, ours, ref, blk, layout, prm, x, data, rng):
    """The structured accumulator ``sa``'s step of the motion and its cost
    (with and without the kept blocks of ``ours``) equal the generic Schur
    back-substitution from ``ref``/``blk`` for a random small step of the
    free parameters (motion to 1e-11 of its scale, cost to 1e-11)."""
    U, gx = ref._U(blk)
    W, _ = ref._W(blk)
    delta = 1e-4 * rng.normal(size=layout.size)
    delta[~layout.free] = 0.0
    prm_new = layout.unpack(layout.pack(prm) + delta, prm)
    x_ref = x + np.linalg.solve(U, (gx - W @ delta)[..., None])[..., 0]
    ea, eg, _ = dynamic_residuals(prm_new, x_ref, data, slice(None))
    for kept in (None, ours.kept):
        x_new, cost = sa.step(prm, x, delta, prm_new, kept=kept, chunk=41)
        np.testing.assert_allclose(x_new, x_ref, rtol=0, atol=1e-11 * np.abs(x).max())
        assert cost == pytest.approx(float((ea ** 2).sum() + (eg ** 2).sum()), rel=1e-11)
