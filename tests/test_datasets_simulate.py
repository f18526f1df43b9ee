"""The simulator: reproducibility, exact noiseless readings through the
shared model, rigid-body consistency, static phase, sensor errors."""

import numpy as np
import pytest

from imuarray.datasets import mimu4444, simulate
from imuarray.datasets import simulator
from imuarray.datasets.simulator import GRAVITY, fibonacci_sphere
from imuarray.fusion.model import ArrayModel

EXACT = dict(position_std=0.0, accel_gain_std=0.0, accel_bias_std=0.0, gyro_gain_std=0.0,
             gyro_bias_std=0.0, accel_noise_density=0.0, gyro_noise_density=0.0,
             accel_range=None, gyro_range=None)


@pytest.fixture(scope="module")
def board8():
    return mimu4444(corners=True)


def test_same_seed_same_log_bit_for_bit(board8):
    kw = dict(duration=20.0, rate=50.0, n_poses=4, drop_prob=0.1, time_jitter=1e-3)
    a, b = simulate(board8, seed=7, **kw), simulate(board8, seed=7, **kw)
    for f in ("time", "accel", "gyro", "accel_valid", "gyro_valid", "pose"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    for f in ("positions", "accel_gain", "gyro_bias", "s", "w", "dw"):
        assert np.array_equal(getattr(a.truth, f), getattr(b.truth, f)), f
    c = simulate(board8, seed=8, **kw)
    assert not np.array_equal(a.truth.positions, c.truth.positions)


def test_readings_are_the_shared_model_at_the_truth(board8):
    log = simulate(board8, duration=10.0, rate=100.0, seed=1, n_poses=3,
                   accel_noise_density=0.0, gyro_noise_density=0.0,
                   accel_range=None, gyro_range=None)
    tr = log.truth
    model = ArrayModel(tr.positions, accel_gain=tr.accel_gain, accel_bias=tr.accel_bias,
                       gyro_gain=tr.gyro_gain, gyro_bias=tr.gyro_bias)
    assert np.array_equal(log.accel, model.accel(tr.s, tr.w, tr.dw))
    assert np.array_equal(log.gyro, model.gyro(tr.w, board8.n_gyro))
    assert np.all(tr.accel_std == 0) and log.accel_valid.all()


def test_exact_mode_gives_perfect_sensors(board8):
    log = simulate(board8, duration=4.0, rate=100.0, seed=2, n_poses=0, **EXACT)
    assert np.array_equal(log.truth.positions, board8.positions)
    assert np.array_equal(log.gyro, np.broadcast_to(log.truth.w[:, None], log.gyro.shape))
    assert np.allclose(log.accel[:, 0], log.truth.s, atol=1e-12)


def test_dw_is_the_derivative_of_w_and_gravity_rotates_with_the_board(board8):
    rate = 2000.0
    log = simulate(board8, duration=3.0, rate=rate, seed=3, n_poses=0, linear_accel=0.0,
                   peak_rate=np.deg2rad(2000.0), **EXACT)
    tr = log.truth
    fd_w = (tr.w[2:] - tr.w[:-2]) * (rate / 2)
    scale = np.abs(tr.dw).max()
    assert np.abs(fd_w - tr.dw[1:-1]).max() < 1e-3 * scale
    # no linear acceleration: s = -Cᵀ g has constant norm and ds/dt = -w × s
    assert np.allclose(np.linalg.norm(tr.s, axis=1), GRAVITY, atol=1e-9)
    fd_s = (tr.s[2:] - tr.s[:-2]) * (rate / 2)
    expected = -np.cross(tr.w[1:-1], tr.s[1:-1])
    assert np.abs(fd_s - expected).max() < 1e-3 * np.abs(expected).max()


def test_orientation_integration_converges(board8, monkeypatch):
    # the default Magnus step against one ten times finer: same gravity direction
    kw = dict(duration=60.0, rate=100.0, seed=5, n_poses=0, linear_accel=0.0,
              peak_rate=np.deg2rad(1500.0), **EXACT)
    default = simulate(board8, **kw).truth.s
    monkeypatch.setattr(simulator, "_MAX_STEP_ANGLE", simulator._MAX_STEP_ANGLE / 10)
    fine = simulate(board8, **kw).truth.s
    assert 0 < np.abs(fine - default).max() < 1e-5 * GRAVITY


def test_peak_rate_and_single_axis(board8):
    peak = np.deg2rad(2500.0)
    log = simulate(board8, duration=10.0, rate=200.0, seed=6, n_poses=0, peak_rate=peak,
                   motion="single-axis", gyro_range=None)
    w = log.truth.w
    assert np.linalg.norm(w, axis=1).max() == pytest.approx(peak, rel=1e-12)
    assert np.all(w[:, :2] == 0)


def test_static_phase_poses(board8):
    n_poses = 12
    log = simulate(board8, duration=80.0, rate=50.0, seed=9, n_poses=n_poses,
                   pose_duration=4.0, transition_duration=1.0)
    tr = log.truth
    assert np.array_equal(log.pose, tr.pose)
    assert sorted(set(tr.pose.tolist()) - {-1}) == list(range(n_poses))
    still = tr.pose >= 0
    assert np.all(tr.w[still] == 0) and np.all(tr.dw[still] == 0)
    assert np.allclose(np.linalg.norm(tr.s[still], axis=1), GRAVITY, atol=1e-9)
    assert np.sum(tr.pose == 0) == 201  # 0 to 4 s at 50 Hz, both ends still
    up = np.array([tr.s[tr.pose == p].mean(0) for p in range(n_poses)]) / GRAVITY
    assert abs(up.mean(0)).max() < 0.15  # spread over the sphere
    cos = up @ up.T - 2 * np.eye(n_poses)
    assert cos.max() < np.cos(np.deg2rad(30))  # no two poses alike
    # transitions and the dynamic phase are labelled -1 and move
    first_transition = np.flatnonzero(tr.pose == 1)[0] - 25  # mid-transition 0 -> 1
    assert tr.pose[first_transition] == -1 and np.abs(tr.w[first_transition]).max() > 0.1
    assert log.truth.pose[-1] == -1 and np.abs(tr.w[-100:]).max() > 1.0


def test_fibonacci_sphere_is_spread():
    v = fibonacci_sphere(50)
    d = np.arccos(np.clip(v @ v.T, -1, 1)) + 10 * np.eye(50)
    assert d.min() > np.deg2rad(20)


def test_noise_std_and_sensor_error_statistics(board8):
    rate = 100.0
    log = simulate(mimu4444(), duration=30.0, rate=rate, seed=10, n_poses=0,
                   accel_range=None, gyro_range=None)
    tr = log.truth
    model = ArrayModel(tr.positions, accel_gain=tr.accel_gain, accel_bias=tr.accel_bias,
                       gyro_gain=tr.gyro_gain, gyro_bias=tr.gyro_bias)
    ea = log.accel - model.accel(tr.s, tr.w, tr.dw)
    eg = log.gyro - model.gyro(tr.w, 32)
    # default densities: 400 µg/√Hz and 0.005 °/s/√Hz, std = density·√rate
    assert tr.accel_std[0] == pytest.approx(400e-6 * 9.80665 * np.sqrt(rate))
    assert tr.gyro_std[0] == pytest.approx(np.deg2rad(0.005) * np.sqrt(rate))
    # ~288,000 draws each: the sample std is within 1 % with overwhelming probability
    assert ea.std() == pytest.approx(tr.accel_std[0], rel=0.01)
    assert eg.std() == pytest.approx(tr.gyro_std[0], rel=0.01)
    dev = tr.positions - mimu4444().positions
    assert dev.std() == pytest.approx(3e-4, rel=0.3)
    assert np.abs(tr.gyro_bias).std() > 0.3 * np.deg2rad(1.0)


def test_saturation_masks_and_clips(board8):
    limit = np.deg2rad(300.0)
    log = simulate(board8, duration=10.0, rate=100.0, seed=11, n_poses=0,
                   peak_rate=np.deg2rad(1000.0), gyro_range=limit, accel_range=2 * GRAVITY)
    over = (np.abs(log.gyro) >= limit).any(axis=-1)
    assert over.any() and np.array_equal(~log.gyro_valid, over)
    assert np.abs(log.gyro).max() == limit
    off = simulate(board8, duration=10.0, rate=100.0, seed=11, n_poses=0,
                   peak_rate=np.deg2rad(1000.0), gyro_range=None, accel_range=None)
    assert off.gyro_valid.all() and np.abs(off.gyro).max() > limit


def test_drops_and_jitter(board8):
    rate = 100.0
    log = simulate(board8, duration=50.0, rate=rate, seed=12, n_poses=0, drop_prob=0.2,
                   time_jitter=1e-3)
    assert 0.75 * 5000 < log.n_samples < 0.85 * 5000
    ideal = np.round(log.time * rate) / rate
    err = log.time - ideal
    assert 0.5e-3 < err.std() < 1.5e-3 and np.abs(err).max() <= 0.45 / rate + 1e-12
    assert log.truth.s.shape == (log.n_samples, 3)


def test_static_phase_filling_the_log(board8):
    # the poses end between the last sample and `duration`: no dynamic sample
    log = simulate(board8, duration=10.0, rate=100.0, seed=0, n_poses=2, pose_duration=4.0,
                   transition_duration=1.995)
    assert log.n_samples == 1000 and log.pose[-1] == 1 and np.all(log.truth.w[-10:] == 0)


@pytest.mark.parametrize("kwargs, match", [
    (dict(n_poses=20, pose_duration=5.0),
     r"static phase .* = 119 s\) does not fit in duration=10 s"),
    (dict(motion="circle"), "motion must be 'random', 'single-axis' or 'handheld'"),
    (dict(accel_noise_density=-1.0), "accel_noise_density must be finite and >= 0"),
    (dict(drop_prob=1.0), r"drop_prob must be in \[0, 1\)"),
])
def test_argument_errors(board8, kwargs, match):
    with pytest.raises(ValueError, match=match):
        simulate(board8, duration=10.0, rate=100.0, seed=0, **kwargs)


def _offsets(K):
    """Along-axis offsets of the x and y axes of the odd triads (as the real
    MIMU4444's bottom-side chips show) plus a cross term, m."""
    d = np.zeros((K, 3, 3))
    d[1::2, 0, 0] = d[1::2, 1, 1] = 5e-4
    d[1::2, 2, 0] = -3e-4
    return d


def test_axis_offsets_are_each_axis_read_at_its_own_point(board8):
    """Axis a of triad k reads Eq. 1 at ``r_k + δ_ka`` (noiseless, exact
    intrinsics); zeros give the log without offsets bit for bit."""
    kw = dict(duration=6.0, rate=100.0, n_poses=0, seed=4, **EXACT)
    plain = simulate(board8, **kw)
    zero = simulate(board8, axis_offsets=np.zeros((8, 3, 3)), **kw)
    assert np.array_equal(plain.accel, zero.accel) and zero.truth.axis_offsets is None
    d = _offsets(8)
    log = simulate(board8, axis_offsets=d, **kw)
    tr = log.truth
    assert np.array_equal(tr.axis_offsets, d) and np.array_equal(log.gyro, plain.gyro)
    from imuarray.fusion.model import accel_physical

    for k in range(8):
        for a in range(3):
            u = accel_physical(tr.s, tr.w, tr.dw, (tr.positions[k] + d[k, a] - tr.positions[0])[None])
            np.testing.assert_allclose(log.accel[:, k, a], u[:, 0, a], rtol=0, atol=1e-12)
    # the odd triads' x axes differ from the plain log by ~ω² × 0.5 mm, the even ones not at all
    assert np.array_equal(log.accel[:, ::2], plain.accel[:, ::2])
    assert np.abs(log.accel[:, 1::2, 0] - plain.accel[:, 1::2, 0]).max() > 1e-3
    # selecting IMUs keeps each triad's offsets
    assert np.array_equal(log.select_imus([3, 2]).truth.axis_offsets, d[[3, 2]])


def test_axis_offsets_with_read_out_timing_and_bad_input(board8):
    from imuarray.datasets.simulator import Regime

    r = Regime.preset("mimu4444-handheld")
    plain = r.simulate(board8, duration=30.0, seed=2)
    zero = simulate(board8, duration=30.0, seed=2, axis_offsets=np.zeros((8, 3, 3)),
                    **{f: getattr(r, f) for f in ("rate", "n_poses", "pose_duration",
                                                  "transition_duration", "position_std",
                                                  "accel_gain_std", "accel_bias_std",
                                                  "gyro_gain_std", "gyro_bias_std",
                                                  "accel_noise_density", "gyro_noise_density",
                                                  "accel_range", "gyro_range", "motion",
                                                  "handheld", "timing")})
    assert np.array_equal(plain.accel, zero.accel, equal_nan=True)
    import dataclasses

    off = dataclasses.replace(r, axis_offsets=_offsets(8)).simulate(board8, duration=30.0,
                                                                    seed=2)
    assert np.array_equal(off.gyro, plain.gyro, equal_nan=True)
    moved = np.abs(np.nan_to_num(off.accel - plain.accel))
    assert moved[:, ::2].max() == 0 and moved[:, 1::2, :2].max() > 0.1  # m/s², fast spins
    assert off.metadata["simulate"]["axis_offsets"][1][0][0] == 5e-4
    with pytest.raises(ValueError, match=r"axis_offsets must be finite offsets in m of shape \(8, 3, 3\)"):
        simulate(board8, duration=2.0, rate=50.0, seed=0, n_poses=0, axis_offsets=np.zeros((8, 3)))
    with pytest.raises(ValueError, match="beyond 1 cm"):
        simulate(board8, duration=2.0, rate=50.0, seed=0, n_poses=0,
                 axis_offsets=np.full((8, 3, 3), 0.5))
