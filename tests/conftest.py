"""Shared fixtures. Every random test draws from an explicitly seeded
``np.random.default_rng``; nothing uses the global numpy seed."""

from pathlib import Path
import os

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def mimu4444_positions():
    """The 32 nominal accelerometer positions of the MIMU4444 board (m),
    written out from the numbering in ../shared/data/mimu4444/README.md,
    independently of imuarray.datasets so that the fusion tests stand alone."""
    i = np.arange(32)
    dx = dy = 6.3e-3
    return np.stack([(i // 8 - 1.5) * dx,
                     np.array([0.5, 1.5, -1.5, -0.5])[(i // 2) % 4] * dy,
                     np.where(i % 2 == 0, 1e-3, -1e-3)], axis=1)


@pytest.fixture
def positions32():
    return mimu4444_positions()


@pytest.fixture
def positions8():
    return mimu4444_positions()[[2, 3, 4, 5, 26, 27, 28, 29]]


def random_motion(rng, n, rate):
    """n samples of motion with |ω| = rate (rad/s) in random directions,
    angular acceleration ~100 rad/s², specific force ~10 m/s²."""
    w = rng.normal(size=(n, 3))
    w *= rate / np.linalg.norm(w, axis=1, keepdims=True)
    dw = 100.0 * rng.normal(size=(n, 3))
    s = 10.0 * rng.normal(size=(n, 3))
    return s, w, dw


def shocks_everywhere(regime):
    """``regime`` with hand-held shocks independent of the rotation rate
    (``shock_rate_power=0``, at the 1300 rad/s² that matches the real runs'
    bursts that way): the first-order read-out timing terms are then the
    main misfit all through the motion, not only in its fastest part as
    on the real runs and the preset."""
    import dataclasses

    return dataclasses.replace(regime, handheld=dataclasses.replace(
        regime.handheld, shock_rate_power=0.0, shock_angular_accel=1300.0))


def mimu4444_data_dir():
    """The real recordings, or None where they are absent."""
    env = os.environ.get("IMUARRAY_MIMU4444")
    path = Path(env) if env else REPO.parent / "shared" / "data" / "mimu4444"
    return path if (path / "exp_1" / "data.bin").exists() else None


#: seeds of the Monte Carlo runs of the online filter on the hand-held regime
HANDHELD_SEEDS = (0, 1, 2, 3)


def handheld_checkpoints(seed, *, duration=60.0, pose_duration=None, transition_duration=None,
                         misfit_weights="auto"):
    """The default :class:`~imuarray.fusion.online.OnlineCalibrator` (read-out
    timing ``"auto"``; ``misfit_weights`` as given) from the nominal layout on
    one record of the ``mimu4444-handheld`` regime (12 static poses first, of
    ``pose_duration`` s and ``transition_duration`` s, the simulator's
    defaults when None; ``duration`` s in all), with the position NEES
    against the truth (in the batch calibrator's gauge) at checkpoints every
    2 s of motion once every coordinate is excited (also
    ``benchmarks/study_online_nees.py``)."""
    import dataclasses

    from imuarray.calibration.solvers import truth_in_gauge
    from imuarray.datasets import mimu4444
    from imuarray.datasets.simulator import Regime
    from imuarray.fusion._threads import one_blas_thread
    from imuarray.fusion.online import OnlineCalibrator
    from imuarray.fusion.online_run import add_pose

    poses = {k: v for k, v in (("pose_duration", pose_duration),
                               ("transition_duration", transition_duration)) if v is not None}
    regime = dataclasses.replace(Regime.preset("mimu4444-handheld"), n_poses=12, **poses)
    log = regime.simulate(mimu4444(corners=True), duration=duration, seed=seed)
    tr = log.truth
    t = truth_in_gauge(tr.positions, tr.accel_gain, tr.accel_bias, tr.gyro_gain, tr.gyro_bias)
    f = OnlineCalibrator(log.board.positions, n_gyro=log.n_gyro, misfit_weights=misfit_weights)
    nees = []
    i, last = 0, None
    with one_blas_thread():  # small products: one BLAS thread is the fast one
        while i < log.n_samples:
            if log.pose[i] >= 0:
                j = i
                while j < log.n_samples and log.pose[j] == log.pose[i]:
                    j += 1
                add_pose(f, log.accel[i:j], log.gyro[i:j], log.accel_valid[i:j],
                         log.gyro_valid[i:j])
                i = j
                continue
            if f.noise_levels_known:
                f.update(log.accel[i], log.gyro[i], time=log.time[i],
                         accel_valid=log.accel_valid[i], gyro_valid=log.gyro_valid[i])
                if f.n_used and (last is None or log.time[i] - last >= 2.0) and not f.not_excited():
                    last = log.time[i]
                    e = (f.positions - t.r)[1:].ravel()
                    nees.append(e @ np.linalg.solve(f.position_cov.reshape(21, 21), e))
            i += 1
    return dict(log=log, truth=t, filter=f, nees=np.array(nees))


@pytest.fixture(scope="session")
def handheld_runs():
    """The default online filter on the ``mimu4444-handheld`` regime, one
    seeded 60 s record per seed of :data:`HANDHELD_SEEDS` (shared by the
    NEES test and the read-out timing tests, the costliest runs of the
    online filter's tests)."""
    return {seed: handheld_checkpoints(seed) for seed in HANDHELD_SEEDS}
