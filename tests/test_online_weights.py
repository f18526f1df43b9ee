"""The online filter's per-sample misfit weights (``misfit_weights="cells"``):
the table of the misfit per cell of ``|ω|`` and ``|ω̇|``, and the filter on a
recording whose readings misfit more the faster the board turns."""

import numpy as np
import pytest

from imuarray.fusion._online_weights import ACCELERATION_EDGES, RATE_EDGES, MisfitCells
from imuarray.fusion.online import OnlineCalibrator

from test_online import _log


def test_cell_weight_is_one_over_its_misfit_floored_at_the_noise():
    cells = MisfitCells(min_count=20)
    assert cells.weights((3, 4)) == (1.0, 1.0)  # nothing seen: the white noise
    for _ in range(20):
        cells.add((3, 4), 4.0, 9.0)
        cells.add((12, 20), 0.5, 0.25)
    np.testing.assert_allclose(cells.weights((3, 4)), (0.25, 1 / 9), rtol=1e-15)
    assert cells.weights((12, 20)) == (1.0, 1.0)  # below the white noise: floored


def test_sparse_cell_takes_the_smallest_block_around_it_that_has_samples():
    cells = MisfitCells(min_count=20)
    for _ in range(20):
        cells.add((2, 2), 10.0, 10.0)
    for _ in range(19):
        cells.add((3, 3), 1000.0, 1000.0)  # too few of its own
    # (3, 3): its 2 × 2 block holds 39 samples
    np.testing.assert_allclose(cells.weights((3, 3))[0], 39 / (200 + 19000), rtol=1e-14)
    # (0, 1): its 2 × 2 block is empty, its 4 × 4 one holds the same 39
    np.testing.assert_allclose(cells.weights((0, 1))[0], 39 / (200 + 19000), rtol=1e-14)
    assert cells.weights((2, 2))[0] == pytest.approx(0.1, rel=1e-14)  # enough of its own


def test_cells_follow_the_edges():
    cells = MisfitCells()
    assert cells.cell(np.array([0.2, 0, 0]), np.array([0, 1.9, 0])) == (0, 0)
    assert cells.cell(np.array([0, 0.3, 0]), np.array([3.0, 0, 0])) == (1, 2)
    big = cells.cell(np.array([100.0, 0, 0]), np.array([0, 0, 1e5]))
    assert big == (RATE_EDGES.size, ACCELERATION_EDGES.size)


def test_frozen_copy_keeps_its_weights_while_it_gathers_afresh():
    cells = MisfitCells(min_count=1)
    cells.add((5, 5), 4.0, 4.0)
    frozen = cells.frozen_copy()
    for _ in range(10):
        frozen.add((5, 5), 100.0, 100.0)
    assert frozen.weights((5, 5)) == (0.25, 0.25)
    frozen.thaw()
    assert frozen.weights((5, 5)) == (0.01, 0.01)
    assert cells.weights((5, 5)) == (0.25, 0.25)


def _heteroscedastic(seed, factor=20.0):
    """20 s of simulated motion (known intrinsics, the model holds) whose
    accelerometer readings get ``factor`` times the white noise more
    wherever the board turns faster than its median rate."""
    log = _log(seed, duration=20.0, n_poses=0, intrinsics=False)
    rng = np.random.default_rng(1000 + seed)
    rate = np.linalg.norm(log.truth.w, axis=1)
    fast = rate > np.median(rate)
    extra = factor * log.truth.accel_std[None, :, None] * rng.normal(size=log.accel.shape)
    accel = log.accel + np.where(fast[:, None, None], extra, 0.0)
    return log, accel, fast


def _run(log, accel, weights):
    f = OnlineCalibrator(log.board.positions, accel_std=log.truth.accel_std,
                         gyro_std=log.truth.gyro_std, n_gyro=log.n_gyro, intrinsics="fixed",
                         timing="off", misfit_weights=weights, initial_misfit=1.0)
    for i in range(log.n_samples):
        f.update(accel[i], log.gyro[i], time=log.time[i], accel_valid=log.accel_valid[i],
                 gyro_valid=log.gyro_valid[i])
    f.settle_timing()
    r = log.truth.positions - log.truth.positions[0]
    e = (f.positions - r)[1:].ravel()
    return e, np.sqrt(np.diag(f.position_cov.reshape(21, 21)))


def test_weights_follow_a_misfit_that_grows_with_the_rate():
    """Where the misfit's variance is a function of the motion's cell (the
    accelerometers 20× noisier above the median rate), the cells weight the
    quiet samples up: σ falls and stays honest. Measured (seeds 1–4): σ 0.13–0.22
    of the uniform weights' (median over the coordinates), error/σ RMS pooled
    1.12 (uniform weights 1.05); with σ 20 % too small it would be 1.40, 20 %
    too large 0.93."""
    z, ratio = [], []
    for seed in range(1, 5):
        log, accel, fast = _heteroscedastic(seed)
        e_w, sd_w = _run(log, accel, "cells")
        _, sd_u = _run(log, accel, "off")
        ratio.append(np.median(sd_w / sd_u))
        z.append(e_w / sd_w)
    assert max(ratio) < 0.35, ratio
    z = np.sqrt(np.mean(np.concatenate(z) ** 2))
    assert 0.95 < z < 1.3, z


def test_cli_filter_takes_the_misfit_weights(tmp_path, capsys):
    """``imuarray filter --misfit-weights cells`` runs the weighted filter:
    on readings that misfit more above the median rate its final σ is
    below the unweighted run's; the summary gives the residuals against the
    static-pose noise either way, and the weighted misfit too."""
    from imuarray.cli import main
    from imuarray.datasets import ArrayLog, write_mcap

    log, accel, _ = _heteroscedastic(2)
    noisy = ArrayLog(log.time, accel, log.gyro, board=log.board, accel_valid=log.accel_valid,
                     gyro_valid=log.gyro_valid)
    write_mcap(noisy, tmp_path / "log.mcap")
    sd = {}
    for w in ("off", "cells"):
        out = tmp_path / f"{w}.csv"
        assert main(["filter", str(tmp_path / "log.mcap"), "-o", str(out), "--misfit-weights", w,
                     "--accel-std", str(float(np.median(log.truth.accel_std))), "--gyro-std",
                     str(float(np.median(log.truth.gyro_std))), "--no-progress"]) == 0
        import csv

        said = capsys.readouterr().out
        assert "× the static-pose noise" in said
        assert ("over the misfit weights" in said) == (w == "cells"), said
        rows = list(csv.DictReader(open(out)))
        cols = [c for c in rows[-1] if "std" in c and c.startswith("r")]
        assert cols, list(rows[-1])
        sd[w] = np.median([float(rows[-1][c]) for c in cols if float(rows[-1][c]) > 0])
    assert sd["cells"] < 0.5 * sd["off"], sd


def _filter(log, weights):
    return OnlineCalibrator(log.board.positions, accel_std=log.truth.accel_std,
                            gyro_std=log.truth.gyro_std, n_gyro=log.n_gyro, intrinsics="fixed",
                            timing="off", misfit_weights=weights, initial_misfit=1.0)


def test_buffer_first_pass_is_unweighted():
    """While the filter buffers its first samples (to learn the weights, or
    the read-out timing), it updates them with uniform weights: their
    readings are taken again with the weights they taught. Until then the
    weighted and the unweighted filter hold the same state."""
    log, accel, _ = _heteroscedastic(2)
    f = {w: _filter(log, w) for w in ("cells", "off")}
    for i in range(600):
        for g in f.values():
            g.update(accel[i], log.gyro[i], time=log.time[i], accel_valid=log.accel_valid[i],
                     gyro_valid=log.gyro_valid[i])
    np.testing.assert_allclose(f["cells"].positions, f["off"].positions, rtol=0, atol=1e-15)
    np.testing.assert_allclose(f["cells"].position_cov, f["off"].position_cov, rtol=1e-12,
                               atol=0)
    # the weighted filter has learnt its table meanwhile: taken again, the
    # buffer moves it (the 20× noisier fast samples weighted down)
    f["cells"].settle_timing()
    sd = {w: np.median(np.sqrt(np.diag(g.position_cov.reshape(21, 21)))) for w, g in f.items()}
    assert sd["cells"] < 0.5 * sd["off"], sd


def test_run_reports_the_state_the_end_of_recording_replay_leaves():
    """A recording shorter than the buffer is taken again at its end (with
    the weights it taught): the last row ``run`` records is that state, the
    one of ``final_positions`` and ``final_position_cov``."""
    from imuarray.datasets import ArrayLog

    log, accel, _ = _heteroscedastic(2)
    noisy = ArrayLog(log.time, accel, log.gyro, board=log.board, accel_valid=log.accel_valid,
                     gyro_valid=log.gyro_valid)
    res = _filter(log, "cells").run(noisy)
    assert res.time[-1] == log.time[-1] and np.all(np.diff(res.time) > 0)
    np.testing.assert_array_equal(res.positions[-1], res.final_positions)
    sd = np.sqrt(np.diag(res.final_position_cov.reshape(21, 21)))
    np.testing.assert_allclose(res.position_std[-1, 1:].ravel(), sd, rtol=1e-12)


def test_default_weights_leave_with_a_timing_not_acquired():
    """Read-out timing in the readings but too little fast motion to acquire
    it (6 s of the hand-held regime, 4 static poses): the gyroscopes misfit
    the simultaneous model, so the default weights (``"auto"``) leave too
    and the result is the uniform filter's, bit for bit; asked for,
    ``"cells"`` stays."""
    import dataclasses

    from imuarray.datasets import mimu4444
    from imuarray.datasets.simulator import Regime

    regime = dataclasses.replace(Regime.preset("mimu4444-handheld"), n_poses=4)
    log = regime.simulate(mimu4444(corners=True), duration=6.0, seed=3)
    out = {}
    for w in ("auto", "off", "cells"):
        f = OnlineCalibrator(log.board.positions, n_gyro=log.n_gyro, misfit_weights=w)
        assert f.misfit_weights == ("cells" if w == "auto" else w)
        out[w] = (f, f.run(log))
    assert not out["auto"][0].timing_locked
    assert out["auto"][0].misfit_weights == "off" and out["cells"][0].misfit_weights == "cells"
    np.testing.assert_array_equal(out["auto"][1].final_positions, out["off"][1].final_positions)
    assert not np.array_equal(out["cells"][1].final_positions, out["off"][1].final_positions)
