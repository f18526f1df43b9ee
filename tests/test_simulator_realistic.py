"""The simulator's realistic regime: per-axis saturation at the MPU-9150
rails, per-chip read-out timing with every reading at its own instant,
the continuous-time motion, the mimu4444-handheld preset against the real
recordings' statistics, and per-axis validity through ArrayLog, the
MIMU4444 reader and MCAP."""

import dataclasses
import os

import numpy as np
import pytest

from conftest import mimu4444_data_dir
from imuarray.datasets import (ArrayLog, Board, load_mimu4444, mimu4444, read_mcap, simulate,
                               write_mcap)
from imuarray.datasets._mcap_frames import FrameLayout
from imuarray.datasets.mimu4444_bin import ACCEL_SCALE, GYRO_SCALE, encode_mimu4444
from imuarray.datasets.simulator import (GRAVITY, HandheldMotion, ReadoutTiming, Regime,
                                         motion_statistics)
from imuarray.fusion.model import ArrayModel, accel_physical, apply_intrinsics

PRESET = Regime.preset("mimu4444-handheld")
SPINNING = dataclasses.replace(PRESET, n_poses=0)  # the whole log is the dynamic phase
NOISELESS = dict(accel_noise_density=0.0, gyro_noise_density=0.0, accel_range=None,
                 gyro_range=None)

# The real runs' range (exp_1..5, benchmarks/RESULTS_simulator_regime.md) widened by
# 10 % of its midpoint on each side: (statistic, real min, real max).
REAL_RANGES = {
    "saturated_share": (0.159, 0.195),
    "rate_p50": (23.46, 26.12), "rate_p90": (39.33, 40.13), "rate_p99": (44.53, 45.58),
    "angular_accel_p50": (836.8, 928.5), "angular_accel_p90": (1117.1, 1255.2),
    "angular_accel_p99": (1320.7, 1514.5),
    "accel_norm_p1": (6.73, 7.76), "accel_norm_p50": (28.46, 31.32),
    "accel_norm_p99": (84.36, 99.08),
    "band_share": (0.204, 0.218),
    "lever_arm_angular_accel_p50": (960.0, 1084.0), "lever_arm_angular_accel_p90": (1452.0, 1671.0),
    "lever_arm_angular_accel_p99": (2471.0, 2775.0), "lever_burst_share": (0.0046, 0.0072),
}


def _flat(st):
    out = {"saturated_share": st.saturated_share, "band_share": st.band_share,
           "lever_burst_share": st.lever_arm_burst_share}
    for name, qs in (("rate", (50, 90, 99)), ("angular_accel", (50, 90, 99)),
                     ("accel_norm", (1, 50, 99)), ("lever_arm_angular_accel", (50, 90, 99))):
        out.update({f"{name}_p{q}": v for q, v in zip(qs, getattr(st, name))})
    return out


@pytest.fixture(scope="module")
def board8():
    return mimu4444(corners=True)


@pytest.fixture(scope="module")
def preset_log(board8):
    return SPINNING.simulate(board8, duration=100.0, seed=21)


# ----------------------------------------------------------- the preset
def test_preset_statistics_fall_in_the_real_bands(preset_log):
    got = _flat(motion_statistics(preset_log))
    for name, (lo, hi) in REAL_RANGES.items():
        pad = 0.1 * 0.5 * (lo + hi)
        assert lo - pad <= got[name] <= hi + pad, (name, got[name], lo, hi)


def test_preset_motion_is_abrupt_and_beyond_the_gyro_range(preset_log):
    tr = preset_log.truth
    moving = np.arange(tr.n_samples) > 62.5 * 2  # after the ramp-in
    rate = np.linalg.norm(tr.w[moving], axis=1)
    accel = np.linalg.norm(tr.dw[moving], axis=1)
    assert np.percentile(rate, 99) > 1.2 * np.deg2rad(2000.0)
    # bursts past 3000 rad/s² in a few samples per thousand, as the real runs'
    # lever-arm |ω̇| shows (REAL_RANGES: 0.4–0.7 % of the dynamic samples)
    assert np.mean(accel > 3000.0) > 0.002 and accel.max() > 4000.0
    # no white-jerk prediction: dw changes by more than its own size from one
    # 16 ms sample to the next at a quarter of the samples
    step = np.linalg.norm(np.diff(tr.dw[moving], axis=0), axis=1)
    assert np.mean(step > accel[:-1]) > 0.25


def test_preset_sensor_levels(preset_log):
    tr, meta = preset_log.truth, preset_log.metadata["simulate"]
    assert preset_log.rate == pytest.approx(62.5)
    assert np.allclose(tr.accel_std, 0.04) and np.allclose(tr.gyro_std, np.deg2rad(0.2))
    assert meta["regime"] == "mimu4444-handheld" and meta["timing"]["accel_delay"] == 1.5e-3
    assert PRESET.gyro_range == pytest.approx(np.deg2rad(32767 / 16.4), rel=1e-15)
    assert PRESET.accel_range == pytest.approx(32767 / 2048 * GRAVITY, rel=1e-15)


def test_unknown_preset_names_the_known_ones():
    with pytest.raises(ValueError, match="no simulator regime 'lab'.*mimu4444-handheld"):
        Regime.preset("lab")


# ------------------------------------------------------------ saturation
def test_saturation_flags_are_exactly_the_readings_at_the_rail(preset_log):
    for y, axis_valid, valid, rail in (
            (preset_log.gyro, preset_log.gyro_axis_valid, preset_log.gyro_valid,
             PRESET.gyro_range),
            (preset_log.accel, preset_log.accel_axis_valid, preset_log.accel_valid,
             PRESET.accel_range)):
        at_rail = np.abs(y) == rail
        assert np.array_equal(~axis_valid, at_rail)
        assert np.abs(y).max() == rail
        assert np.array_equal(valid, axis_valid.all(axis=-1))
    flagged = ~preset_log.gyro_axis_valid
    # most saturated gyroscope triads keep valid axes
    partial = flagged.any(axis=-1) & ~flagged.all(axis=-1)
    assert partial.sum() > 0.5 * flagged.any(axis=-1).sum()
    assert flagged.any(axis=(1, 2)).mean() > 0.1


def test_saturation_off_keeps_every_axis(board8):
    log = simulate(board8, duration=5.0, rate=62.5, seed=3, n_poses=0, motion="handheld",
                   gyro_range=None, accel_range=None)
    assert log.gyro_axis_valid.all() and np.abs(log.gyro).max() > np.deg2rad(2000.0)


# ---------------------------------------------------------------- timing
@pytest.fixture(scope="module")
def timed(board8):
    """A noiseless, unclipped preset log (intrinsics and timing kept)."""
    r = dataclasses.replace(SPINNING, **NOISELESS)
    return r.simulate(board8, duration=20.0, seed=4)


def test_every_reading_is_the_model_at_its_own_instant(timed, board8):
    tr = timed.truth
    t = timed.time
    c = tr.accel_delay
    for k in range(board8.n_accel):
        s, w, dw = tr.motion.evaluate(t + tr.readout_offset[:, k] - c)
        r = tr.positions[k:k + 1] - tr.positions[0]
        u = accel_physical(s, w, dw, r)
        expected = apply_intrinsics(u, tr.accel_gain[k:k + 1], tr.accel_bias[k:k + 1])
        assert np.abs(timed.accel[:, k:k + 1] - expected).max() < 1e-9
        _, w, _ = tr.motion.evaluate(t + tr.readout_offset[:, k])
        expected = apply_intrinsics(w[:, None], tr.gyro_gain[k:k + 1], tr.gyro_bias[k:k + 1])
        # 1e-9: the rounding of t_i + τ (≈ 4e-15 s at 20 s) times dw
        assert np.abs(timed.gyro[:, k:k + 1] - expected).max() < 1e-9
    # and not at the frame's time: the offsets matter at this motion
    model = ArrayModel(tr.positions, accel_gain=tr.accel_gain, accel_bias=tr.accel_bias,
                       gyro_gain=tr.gyro_gain, gyro_bias=tr.gyro_bias)
    frame_time = model.accel(tr.s, tr.w, tr.dw)
    assert np.sqrt(np.mean((timed.accel - frame_time) ** 2)) > 1.0  # m/s², vs 0.04 noise


def test_timing_truth_is_a_sawtooth_per_chip(timed):
    tr = timed.truth
    P, phase, beat = tr.readout_period, tr.readout_phase, tr.beat_frequency
    assert P == 1e-3 and tr.accel_delay == 1.5e-3
    assert np.all((phase >= 0) & (phase < 1))
    assert np.all((beat >= -2.6) & (beat <= 1.1)) and np.ptp(beat) > 0.5
    ideal = P * ((phase + np.outer(timed.time, beat)) % 1.0)
    # away from the wraps the remainder is the white 0.06 ms (20 s: drift negligible)
    err = tr.readout_offset - ideal
    inner = (ideal > 0.2 * P) & (ideal < 0.8 * P)
    assert np.std(err[inner]) == pytest.approx(0.06e-3, rel=0.1)
    assert abs(np.mean(err[inner])) < 0.01e-3


def test_zero_timing_is_no_timing_bit_for_bit(board8):
    zero = ReadoutTiming(period=0.0, jitter=0.0, accel_delay=0.0)
    assert zero.is_zero
    for kw in (dict(rate=100.0, n_poses=4), dict(rate=62.5, n_poses=0, motion="handheld")):
        a = simulate(board8, duration=12.0, seed=9, **kw)
        b = simulate(board8, duration=12.0, seed=9, timing=zero, **kw)
        for f in ("time", "accel", "gyro", "accel_axis_valid", "gyro_axis_valid", "pose"):
            assert np.array_equal(getattr(a, f), getattr(b, f)), f
        for f in ("positions", "accel_gain", "gyro_bias", "s", "w", "dw"):
            assert np.array_equal(getattr(a.truth, f), getattr(b.truth, f)), f
        assert b.truth.readout_offset is None


def test_untimed_handheld_readings_are_the_shared_model_at_the_truth(board8):
    log = simulate(board8, duration=10.0, rate=62.5, seed=5, n_poses=2, motion="handheld",
                   **NOISELESS)
    tr = log.truth
    model = ArrayModel(tr.positions, accel_gain=tr.accel_gain, accel_bias=tr.accel_bias,
                       gyro_gain=tr.gyro_gain, gyro_bias=tr.gyro_bias)
    assert np.array_equal(log.accel, model.accel(tr.s, tr.w, tr.dw))
    assert np.array_equal(log.gyro, model.gyro(tr.w, board8.n_gyro))


def test_a_vanishing_timing_converges_to_the_frame_readings(board8):
    # the continuous-time path (fine grid, splines, Magnus kernel) against the
    # frame-time path of the smooth motion, 1 ns offsets
    kw = dict(duration=10.0, rate=100.0, seed=6, n_poses=3, **NOISELESS)
    frame = simulate(board8, **kw)
    tiny = simulate(board8, timing=ReadoutTiming(period=1e-9, jitter=0.0, accel_delay=0.0),
                    **kw)
    assert tiny.truth.motion is not None and frame.truth.motion is None
    assert np.abs(tiny.truth.w - frame.truth.w).max() < 1e-12
    assert 0 < np.abs(tiny.accel - frame.accel).max() < 1e-6
    assert np.abs(tiny.gyro - frame.gyro).max() < 1e-6


def test_timing_truth_follows_drops_and_imu_selection(board8):
    log = PRESET.simulate(board8, duration=20.0, seed=8, drop_prob=0.2)
    assert log.truth.readout_offset.shape == (log.n_samples, 8)
    sub = log.select_imus([5, 2])
    assert np.array_equal(sub.truth.readout_offset, log.truth.readout_offset[:, [5, 2]])
    assert np.array_equal(sub.truth.beat_frequency, log.truth.beat_frequency[[5, 2]])
    assert sub.gyro_axis_valid.shape == (log.n_samples, 2, 3)


@pytest.mark.parametrize("kwargs, match", [
    (dict(period=-1e-3), "ReadoutTiming.period must be finite and >= 0"),
    (dict(beat_range=(1.0, -1.0)), "beat_range must be"),
    (dict(accel_delay=0.05), "beyond 20 ms"),
])
def test_timing_argument_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ReadoutTiming(**kwargs)


def test_handheld_argument_errors(board8):
    with pytest.raises(ValueError, match="pass motion='handheld'"):
        simulate(board8, duration=5.0, rate=62.5, seed=0, handheld=HandheldMotion())
    with pytest.raises(ValueError, match="shock_frequency must stay <= 200 Hz"):
        HandheldMotion(shock_frequency=(50.0, 400.0))


# ------------------------------------------------------ continuous motion
def test_trajectory_is_a_rigid_body_between_the_nodes(board8):
    # no linear acceleration: s is gravity in the board frame, |s| = g at any
    # instant, and dw is the derivative of w
    still_hand = HandheldMotion(hand_accel=0.0, shock_accel=0.0)
    log = simulate(board8, duration=8.0, rate=62.5, seed=10, n_poses=2, motion="handheld",
                   handheld=still_hand, **NOISELESS)
    motion = log.truth.motion
    rng = np.random.default_rng(0)
    t = rng.uniform(0.0, log.time[-1], 4000)
    s, w, dw = motion.evaluate(t)
    assert np.abs(np.linalg.norm(s, axis=1) - GRAVITY).max() < 1e-6
    h = 1e-6
    fd = (motion.evaluate(t + h)[1] - motion.evaluate(t - h)[1]) / (2 * h)
    assert np.abs(fd - dw).max() < 1e-5 * np.abs(dw).max()
    # ds/dt = −w × s without linear acceleration
    fd_s = (motion.evaluate(t + h)[0] - motion.evaluate(t - h)[0]) / (2 * h)
    assert np.abs(fd_s + np.cross(w, s)).max() < 1e-4 * np.abs(fd_s).max()
    with pytest.raises(ValueError, match="beyond the trajectory's end"):
        motion.evaluate([log.time[-1] + 1.0])


# --------------------------------------------------------- per-axis masks
def test_axis_masks_give_the_triad_masks():
    board = Board.from_positions(np.zeros((2, 3)))
    axis = np.ones((3, 2, 3), dtype=bool)
    axis[1, 0, 2] = False
    log = ArrayLog(np.arange(3) / 10, np.zeros((3, 2, 3)), np.zeros((3, 2, 3)), board=board,
                   gyro_axis_valid=axis)
    assert log.gyro_valid.tolist() == [[True, True], [False, True], [True, True]]
    assert log.accel_axis_valid is None and log.accel_valid.all()
    assert log.slice_samples(1, 3).gyro_axis_valid.shape == (2, 2, 3)
    assert log.select_imus([1]).gyro_axis_valid[:, 0].all()
    # both given: a triad masked while all its axes are valid loses its axes;
    # the triad masks equal to the axes' reduction change nothing
    triad = log.gyro_valid.copy()
    triad[2, 1] = False  # e.g. a triad masked by a consumer
    both = ArrayLog(np.arange(3) / 10, np.zeros((3, 2, 3)), np.zeros((3, 2, 3)), board=board,
                    gyro_axis_valid=axis, gyro_valid=triad)
    assert both.gyro_valid.tolist() == [[True, True], [False, True], [True, False]]
    assert np.array_equal(both.gyro_axis_valid.all(axis=-1), both.gyro_valid)
    assert both.gyro_axis_valid[1, 0].tolist() == [True, True, False]
    assert not both.gyro_axis_valid[2, 1].any()
    # a consumer that masks a triad of a log masks its axes
    masked = log._replace(gyro_valid=triad)
    assert np.array_equal(masked.gyro_axis_valid, both.gyro_axis_valid)
    assert np.array_equal(log._replace(pose=None).gyro_axis_valid, axis)


def test_mimu4444_reader_flags_each_board_axis():
    raw = np.zeros((4, 8, 6), dtype=np.int16)
    raw[:, :, 2] = 2048
    raw[1, 0, 3] = 32767  # top IMU: sensor x is board x
    raw[2, 1, 3] = -32768  # bottom IMU: sensor x is board −y
    raw[3, 1, 2] = 32767  # bottom accelerometer z is board −z
    raw[3, 2, 4] = 32766  # one count short of the rail: valid
    path = os.path.join(os.environ.get("TMPDIR", "/tmp"), f"axes_{os.getpid()}.bin")
    with open(path, "wb") as f:
        f.write(encode_mimu4444(raw, ticks=1024000 * np.arange(4)))
    try:
        log = load_mimu4444(path)
    finally:
        os.remove(path)
    flagged = np.argwhere(~log.gyro_axis_valid).tolist()
    assert flagged == [[1, 0, 0], [2, 1, 1]]
    assert np.argwhere(~log.accel_axis_valid).tolist() == [[3, 1, 2]]
    assert np.array_equal(log.gyro_valid, log.gyro_axis_valid.all(axis=-1))


def test_real_flags_are_the_rail_readings():
    data = mimu4444_data_dir()
    if data is None:
        pytest.skip("MIMU4444 recordings absent (../shared/data/mimu4444 or $IMUARRAY_MIMU4444)")
    log = load_mimu4444(data / "exp_1" / "data.bin").slice_samples(31000, 35000)
    for y, axis_valid, scale in ((log.gyro, log.gyro_axis_valid, GYRO_SCALE),
                                 (log.accel, log.accel_axis_valid, ACCEL_SCALE)):
        counts = np.round(np.abs(y) / scale)
        assert np.array_equal(~axis_valid, counts >= 32767)
    assert (~log.gyro_axis_valid).any()


def test_axis_masks_round_trip_through_mcap(preset_log, tmp_path):
    log = preset_log.slice_samples(0, 2000)
    path = write_mcap(log, tmp_path / "sat.mcap")
    back = read_mcap(path)
    assert back.metadata["mcap"]["has_axis_valid"] == "true"
    assert np.array_equal(back.gyro_axis_valid, log.gyro_axis_valid)
    assert np.array_equal(back.accel_axis_valid, log.accel_axis_valid)
    assert np.array_equal(back.gyro_valid, log.gyro_valid)
    # a reader that predates the per-axis fields: its fixed layout does not
    # match, every frame goes through protobuf, the triad data are the same
    old = FrameLayout(log.n_accel, log.n_gyro, log.pose is not None)
    new = FrameLayout(log.n_accel, log.n_gyro, log.pose is not None, True)
    frames = new.encode(np.arange(3), log.accel[:3], log.gyro[:3], log.accel_valid[:3],
                        log.gyro_valid[:3], log.pose[:3], accel_axis_valid=log.accel_axis_valid[:3],
                        gyro_axis_valid=log.gyro_axis_valid[:3])
    decoded = old.decode([row.tobytes() for row in frames], "old reader")
    assert np.array_equal(decoded["gyro"], log.gyro[:3])
    assert np.array_equal(decoded["gyro_valid"], log.gyro_valid[:3])


def test_mcap_without_partial_saturation_keeps_the_old_layout(board8, tmp_path):
    log = simulate(board8, duration=2.0, rate=100.0, seed=1, n_poses=0)
    assert log.gyro_axis_valid.all()
    back = read_mcap(write_mcap(log, tmp_path / "plain.mcap"))
    assert "has_axis_valid" not in back.metadata["mcap"]
    assert back.gyro_axis_valid is None and back.gyro_valid.all()


@pytest.fixture(scope="module")
def alone(board8):
    """The continuous-time motion of one handheld component at a time."""
    def run(**kw):
        params = dict(twist_rate=0.0, wander_rate=0.0, hand_accel=0.0,
                      shock_angular_accel=0.0, shock_accel=0.0)
        params.update(kw)
        log = simulate(board8, duration=120.0, rate=62.5, seed=12, n_poses=0,
                       motion="handheld", handheld=HandheldMotion(**params), **NOISELESS)
        motion = log.truth.motion
        after_ramp = slice(int(2.0 / motion.step), None)
        return motion.w[after_ramp], motion.s[after_ramp]
    return run


def _rms_norm(x):
    return np.sqrt(np.mean(np.sum(x * x, axis=1)))


def test_handheld_components_have_their_documented_size(alone):
    p = HandheldMotion()
    w, _ = alone(twist_rate=30.0)
    assert _rms_norm(w) == pytest.approx(30.0, rel=0.08)
    w, _ = alone(wander_rate=5.0)
    assert _rms_norm(w) == pytest.approx(np.sqrt(3) * 5.0, rel=0.05)
    w, s = alone(hand_accel=10.0)  # no rotation: s − s̄ is the world acceleration
    assert np.all(w == 0)
    assert _rms_norm(s - s.mean(axis=0)) == pytest.approx(np.sqrt(3) * 10.0, rel=0.05)
    # shocks: energy per pulse P² T √π / 2, P and T log-normal, f log-uniform
    f1, f2 = p.shock_frequency
    energy = (p.shock_rate * np.exp(2 * p.shock_spread**2) * p.shock_width * np.exp(0.045)
              * np.sqrt(np.pi) / 2)
    _, s = alone(shock_accel=40.0)
    assert _rms_norm(s - s.mean(axis=0)) == pytest.approx(40.0 * np.sqrt(energy), rel=0.08)
    inv_f2 = (f1**-2 - f2**-2) / (2 * np.log(f2 / f1)) / (2 * np.pi) ** 2  # E[1/(2πf)²]
    w, _ = alone(shock_angular_accel=3000.0)
    assert _rms_norm(w) == pytest.approx(3000.0 * np.sqrt(energy * inv_f2), rel=0.08)


def test_a_timed_log_pickles_with_its_continuous_motion(board8):
    import pickle
    log = PRESET.simulate(board8, duration=10.0, seed=13)
    back = pickle.loads(pickle.dumps(log))
    t = np.linspace(0.0, log.time[-1], 50)
    for a, b in zip(log.truth.motion.evaluate(t), back.truth.motion.evaluate(t)):
        assert np.array_equal(a, b)


def _power_share(x, step, lo, hi):
    """Share of the power of x (n, 3) (mean removed) between lo and hi Hz."""
    X = np.abs(np.fft.rfft(x - x.mean(axis=0), axis=0)) ** 2
    f = np.fft.rfftfreq(x.shape[0], step)
    return float(X[(f >= lo) & (f <= hi)].sum() / X[1:].sum())


def test_shocks_ring_in_their_bands(board8):
    """The shocks' angular part rings in ``shock_frequency``, the linear part
    in ``shock_accel_frequency`` (each a log-uniform frequency per shock,
    under a Gaussian envelope of 6 ms, which spreads a pulse by about 27 Hz
    RMS); with ``shock_accel_frequency=None`` both share one frequency."""
    def spectra(**kw):
        params = dict(twist_rate=0.0, wander_rate=0.0, hand_accel=0.0, shock_angular_accel=3000.0,
                      shock_accel=40.0, shock_frequency=(120.0, 200.0))
        params.update(kw)
        log = simulate(board8, duration=30.0, rate=62.5, seed=4, n_poses=0, motion="handheld",
                       handheld=HandheldMotion(**params), **NOISELESS)
        m = log.truth.motion
        keep = slice(int(2.0 / m.step), None)
        return m.step, m.w[keep], m.s[keep]
    step, w, s = spectra(shock_accel_frequency=(20.0, 45.0))
    assert _power_share(w, step, 90.0, 260.0) > 0.9
    assert _power_share(s, step, 0.0, 80.0) > 0.9
    step, w, s = spectra(shock_accel_frequency=None)
    assert _power_share(s, step, 90.0, 260.0) > 0.9
    with pytest.raises(ValueError, match="shock_accel_frequency must stay <= 200 Hz"):
        HandheldMotion(shock_accel_frequency=(50.0, 400.0))
    with pytest.raises(ValueError, match="shock_accel_frequency must be"):
        HandheldMotion(shock_accel_frequency=(45.0, 20.0))


#: The misfit the default calibration leaves on the real runs (mean whitened
#: squared residual of the moving samples, ``metadata["misfit_weights"]``),
#: exp_1..5 (benchmarks/RESULTS_simulator_regime.md, "The misfit a calibration
#: leaves"): (lowest, highest run).
REAL_MISFIT = {"accel_misfit": (75.4, 122.3), "gyro_misfit": (18.8, 36.2)}


def test_preset_leaves_the_real_misfit_after_calibration(board8):
    """A 60 s record of the preset (12 static poses, seed 0), the default
    ``calibrate(log, model="full")``: the misfit it leaves is the real runs'.
    The real misfit also holds what the simulator leaves out, so the
    preset's may lie below the real range, by at most half its lowest run,
    and above it by at most 20 %. Measured 95.9 (accelerometers) and 14.1
    (gyroscopes); the shocks before (60–200 Hz, 3000 rad/s²) gave 1202.5
    and 304.2."""
    from imuarray.calibration import calibrate

    log = dataclasses.replace(PRESET, n_poses=12).simulate(board8, duration=60.0, seed=0)
    got = calibrate(log, model="full").metadata["misfit_weights"]
    for name, (lo, hi) in REAL_MISFIT.items():
        assert 0.5 * lo < got[name] < 1.2 * hi, (name, got[name], lo, hi)
