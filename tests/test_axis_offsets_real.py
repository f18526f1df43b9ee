"""The default calibration of real MIMU4444 runs with the board's measured
per-axis sensing points (``mimu4444(corners=True, measured=True)``, what
``load_mimu4444`` gives; ``benchmarks/RESULTS_axis_offsets.md``).

Three of the five shared runs, calibrated by the default
``calibrate(log, model="full")``: their run-to-run scatter is within the
20 µm acceptance with σ within 2× of it, where the same runs without the
offsets and the weights scatter by about 30 µm. The board data were
measured on these runs among others (the leave-one-out figures, where no
run uses its own offsets, are in the results file); on recordings of the
board they were not measured on they are board data like the layout.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import mimu4444_data_dir

from imuarray.calibration import calibrate
from imuarray.calibration.axis_points import estimate_axis_offsets
from imuarray.datasets import load_mimu4444, mimu4444

DATA = mimu4444_data_dir()
RUNS = (1, 3, 5)

pytestmark = pytest.mark.skipif(DATA is None, reason="MIMU4444 recordings absent "
                                "(../shared/data/mimu4444 or $IMUARRAY_MIMU4444)")


def _scatter(cals):
    """Run-to-run std (m) of the 21 non-reference coordinates, and their σ
    (RMS over the runs)."""
    P = np.stack([c.positions for c in cals])
    S = np.stack([c.position_std for c in cals])
    return P[:, 1:].std(axis=0, ddof=1).ravel(), np.sqrt(np.mean(S[:, 1:] ** 2, axis=0)).ravel()


@pytest.fixture(scope="module")
def logs():
    return [load_mimu4444(DATA / f"exp_{r}" / "data.bin") for r in RUNS]


@pytest.fixture(scope="module")
def default_cals(logs):
    return [calibrate(lg, model="full") for lg in logs]


def test_the_loader_gives_the_measured_board(logs):
    b = logs[0].board
    assert b == mimu4444(corners=True, measured=True)
    assert b.has_axis_offsets and b.axis_offset_std is not None
    # the bottom-side chips' x and y axes sense about 0.6 mm along their own axis
    along = np.stack([b.axis_offsets[:, 0, 0], b.axis_offsets[:, 1, 1]], axis=1)
    assert np.all((along[1::2] > 4e-4) & (along[1::2] < 8e-4)), along
    assert np.all(np.abs(along[2::2]) < 2e-4), along


def test_default_calibration_scatter_within_the_acceptance(logs, default_cals):
    for c in default_cals:
        assert c.timing is not None
        assert np.array_equal(c.axis_offsets, logs[0].board.axis_offsets)
        assert "misfit_weights" in c.metadata
        sys_ = np.asarray(c.metadata["axis_offset_position_std_m"])
        assert sys_.shape == (8, 3) and np.all(sys_[1:] > 0)
    sd, sig = _scatter(default_cals)
    rms = np.sqrt(np.mean(sd ** 2))
    ratio = np.sqrt(np.mean(sig ** 2) / np.mean(sd ** 2))
    assert rms < 20e-6, rms
    assert 0.5 < ratio < 2.0, ratio


def test_without_the_board_data_the_scatter_is_larger(logs, default_cals):
    """The power of the test above: the same runs without the offsets and
    the weights scatter by about 30 µm RMS."""
    plain = [calibrate(lg, model="full", axis_offsets="off", weights="off") for lg in logs]
    sd0, _ = _scatter(plain)
    sd, _ = _scatter(default_cals)
    assert np.sqrt(np.mean(sd0 ** 2)) > 25e-6
    assert np.sqrt(np.mean(sd ** 2)) < 0.7 * np.sqrt(np.mean(sd0 ** 2))


def test_the_board_offsets_leave_little_for_a_fit_on_a_run(logs, default_cals):
    """Fitted again on a run calibrated with them, the offsets take 1–2 % of
    the accelerometer misfit away (13–18 % on the runs calibrated without
    them), and the bottom triads' along-axis offsets grow by a fifth at
    most (exp_1, exp_3: 5–119 µm of 590–660 µm; the one-step fit finds only
    part of an offset, ``benchmarks/RESULTS_axis_offsets.md``)."""
    b = logs[1].board
    fit = estimate_axis_offsets(logs[1], default_cals[1], offsets=b.axis_offsets)
    assert fit.removed_share < 0.03, fit.removed_share
    along = np.stack([b.axis_offsets[1::2, 0, 0], b.axis_offsets[1::2, 1, 1]])
    moved = np.stack([fit.offsets[1::2, 0, 0], fit.offsets[1::2, 1, 1]]) - along
    assert np.all(np.abs(moved) < 0.25 * along), moved / along
