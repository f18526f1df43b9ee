"""The real board's accelerometer axes do not share one sensing point
(``benchmarks/study_size_effect.py``, ``benchmarks/RESULTS_size_effect.md``):
on a real MIMU4444 run the bottom-side triads' x and y axes sense about half
a millimetre further along their own axis than the top-side triads', and
these offsets take a share of the accelerometer misfit away that one point
per triad on the simulator does not show.

This keeps the study's claim checked on the recordings as the library's
timing model and loaders change: a wrong axis map of the bottom chips, or a
timing model that absorbed the effect, moves these figures. The fit is
:func:`imuarray.calibration.axis_points.estimate_axis_offsets` after a
calibration without the board's offsets.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import mimu4444_data_dir

from imuarray.calibration import calibrate
from imuarray.calibration.axis_points import estimate_axis_offsets
from imuarray.datasets import load_mimu4444

DATA = mimu4444_data_dir()


@pytest.mark.skipif(DATA is None, reason="MIMU4444 recordings absent (../shared/data/mimu4444 "
                                         "or $IMUARRAY_MIMU4444)")
def test_bottom_triads_axes_sense_further_along_their_axis():
    log_ = load_mimu4444(DATA / "exp_3" / "data.bin")
    cal = calibrate(log_, model="full", axis_offsets="off", weights="off")
    fit = estimate_axis_offsets(log_, cal)
    d = fit.offsets
    along = np.stack([d[:, 0, 0], d[:, 1, 1]], axis=1) * 1e6  # µm, (K, 2): x axis along x, y along y
    bottom, top = along[1::2], along[2::2]  # triad 0 (top) is the reference
    # five runs: bottom 484–554 µm (run-to-run std 5–47), top −75 to 92 µm
    assert np.all((bottom > 350) & (bottom < 750)), bottom
    assert np.all(np.abs(top) < 200), top
    # the fit's own σ (misfit-scaled) is far below the offsets
    assert np.all(fit.std[1::2, :2, :] * 1e6 < 40)
    assert 0.08 < fit.removed_share < 0.30, fit.removed_share  # five runs: 13.2–18.2 %


def test_the_simulator_with_one_point_per_triad_shows_no_such_share():
    """The control: the hand-held preset (one sensing point per triad, its
    read-out timing and shocks) leaves the offsets almost nothing to take
    (0.0–0.1 % measured at 120–600 s, against 13–18 % on the real runs)."""
    from imuarray.datasets import mimu4444
    from imuarray.datasets.simulator import Regime

    log_ = Regime.preset("mimu4444-handheld").simulate(mimu4444(corners=True), duration=120.0,
                                                       seed=0)
    cal = calibrate(log_, model="full", weights="off")
    assert estimate_axis_offsets(log_, cal).removed_share < 0.01
