"""Named simulator regimes (:class:`Regime`: the sampling, motion, sensor
errors and read-out timing of one kind of recording, e.g. the MIMU4444 moved
by hand), and the motion statistics that compare a simulated log with a
recording (:func:`motion_statistics`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from imuarray.datasets.readout import ReadoutTiming
from imuarray.datasets.trajectory import HandheldMotion
from imuarray.fusion.model import GRAVITY

__all__ = ["Regime", "REGIMES", "MotionStatistics", "motion_statistics"]


@dataclass(frozen=True)
class Regime:
    """A named set of :func:`~imuarray.datasets.simulator.simulate` options: the sampling, motion, sensor
    errors and read-out timing of one kind of recording.

    Every field is the :func:`~imuarray.datasets.simulator.simulate` argument of the same name, in SI
    units; vary one with :func:`dataclasses.replace`.

    Examples
    --------
    >>> import dataclasses
    >>> from imuarray.datasets import mimu4444
    >>> r = Regime.preset("mimu4444-handheld")
    >>> r.rate, round(float(np.rad2deg(r.gyro_range)), 2)
    (62.5, 1997.99)
    >>> log = r.simulate(mimu4444(corners=True), duration=20.0, seed=1)
    >>> log.n_samples, log.truth.readout_offset.shape
    (1250, (1250, 8))
    >>> still = dataclasses.replace(r, timing=None).simulate(
    ...     mimu4444(corners=True), duration=20.0, seed=1)
    >>> still.truth.readout_offset is None
    True
    """

    name: str
    rate: float
    n_poses: int
    pose_duration: float | None
    transition_duration: float | None
    position_std: float
    accel_gain_std: float
    accel_bias_std: float
    gyro_gain_std: float
    gyro_bias_std: float
    accel_noise_density: float
    gyro_noise_density: float
    accel_range: float | None
    gyro_range: float | None
    motion: str
    handheld: HandheldMotion | None
    timing: ReadoutTiming | None
    peak_rate: float = np.deg2rad(1000.0)
    linear_accel: float = 2.0
    axis_offsets: np.ndarray | None = None

    @classmethod
    def preset(cls, name):
        """The regime called ``name`` (a key of :data:`REGIMES`)."""
        try:
            return REGIMES[name]
        except KeyError:
            raise ValueError(f"no simulator regime {name!r}; the presets are "
                             f"{', '.join(sorted(REGIMES))}") from None

    def simulate(self, board, *, duration, seed, drop_prob=0.0, time_jitter=0.0):
        """:func:`~imuarray.datasets.simulator.simulate` with this regime's options.

        Parameters
        ----------
        board : Board
        duration : float, keyword-only — s
        seed : int, keyword-only
        drop_prob, time_jitter : float — as in
            :func:`~imuarray.datasets.simulator.simulate`

        Returns
        -------
        ArrayLog
            ``metadata["simulate"]["regime"]`` names the regime.
        """
        from imuarray.datasets.simulator import simulate  # it imports this module

        options = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                   if f.name != "name"}
        log = simulate(board, duration=duration, seed=seed, drop_prob=drop_prob,
                       time_jitter=time_jitter, **options)
        log.metadata["simulate"]["regime"] = self.name
        return log


def _mimu4444_handheld():
    rate = 62.5
    return Regime(
        name="mimu4444-handheld", rate=rate, n_poses=20, pose_duration=None,
        transition_duration=None, position_std=3e-4,
        # gains off by ~0.5–1 %, gyro biases up to ~2 °/s, accel biases 0.2–0.5 m/s²
        accel_gain_std=5e-3, accel_bias_std=0.25, gyro_gain_std=5e-3,
        gyro_bias_std=np.deg2rad(1.0),
        # per-sample noise 0.04 m/s² and 0.2 °/s at 62.5 Hz
        accel_noise_density=0.04 / np.sqrt(rate),
        gyro_noise_density=np.deg2rad(0.2) / np.sqrt(rate),
        # MPU-9150 rails: ±32767 counts at 2048 counts/g and 16.4 counts/(°/s)
        accel_range=32767 / 2048 * GRAVITY, gyro_range=np.deg2rad(32767 / 16.4),
        motion="handheld", handheld=HandheldMotion(), timing=ReadoutTiming())


#: The named regimes of :meth:`Regime.preset`. ``"mimu4444-handheld"``: the
#: MIMU4444 recordings (8 or 32 MPU-9150 at 62.5 Hz, moved by hand),
#: compared with the real runs in ``benchmarks/RESULTS_simulator_regime.md``.
REGIMES = {"mimu4444-handheld": _mimu4444_handheld()}


# ------------------------------------------------ comparing with recordings
@dataclass(frozen=True)
class MotionStatistics:
    """What a recording's dynamic phase looks like, from its readings alone
    (so that a simulated log and a real one are measured the same way).

    Attributes
    ----------
    duration : float — s, length of the dynamic phase
    saturated_share : float
        Share of its samples with at least one gyroscope axis flagged
        invalid (per-axis masks; triad masks where the log has none).
    rate : ndarray, shape (3,)
        50th, 90th, 99th percentile of ``|w|``, rad/s, ``w`` the mean of the
        valid gyroscope triads of a sample (samples without one left out).
    angular_accel : ndarray, shape (3,)
        The same percentiles of ``|Δw| / Δt`` between consecutive samples, rad/s².
    lever_arm_angular_accel : ndarray, shape (3,)
        The same percentiles of the ``|ω̇|`` the accelerometers' lever arms
        give at each sample (:func:`~imuarray.fusion.motion.estimate_motion`
        at the board's nominal layout, intrinsics unit), rad/s²: unlike
        ``Δw/Δt`` it sees bursts shorter than a sample.
    lever_arm_burst_share : float
        Share of the samples where that ``|ω̇|`` exceeds 3000 rad/s².
    accel_norm : ndarray, shape (3,)
        1st, 50th, 99th percentile of ``|s|``, m/s², ``s`` the mean of the
        valid accelerometer triads.
    band_share : float
        Share of the power of ``s`` (mean removed; a sample without a valid
        triad counts as the mean) in ``band``, of all power above 0 Hz.
    band : tuple of float — Hz
    """

    duration: float
    saturated_share: float
    rate: np.ndarray
    angular_accel: np.ndarray
    accel_norm: np.ndarray
    band_share: float
    band: tuple
    lever_arm_angular_accel: np.ndarray
    lever_arm_burst_share: float


def _mean_valid(y, valid):
    count = valid.sum(axis=1)
    total = np.where(valid[..., None], y, 0.0).sum(axis=1)
    out = np.full(total.shape, np.nan)
    np.divide(total, count[:, None], out=out, where=count[:, None] > 0)
    return out


def motion_statistics(log, *, band=(20.0, 31.25)):
    """Statistics of a log's dynamic phase (see :class:`MotionStatistics`).

    The dynamic phase is ``segment_static(log).dynamic``: the longest
    stretch outside the static poses.

    Parameters
    ----------
    log : ArrayLog
    band : tuple of float, keyword-only — Hz (default: 20 Hz to the Nyquist
        frequency of 62.5 Hz sampling)

    Returns
    -------
    MotionStatistics

    Examples
    --------
    >>> import dataclasses
    >>> from imuarray.datasets import mimu4444
    >>> spinning = dataclasses.replace(Regime.preset("mimu4444-handheld"), n_poses=0)
    >>> st = motion_statistics(spinning.simulate(mimu4444(corners=True), duration=60.0,
    ...                                          seed=0))
    >>> bool(st.rate[2] > np.deg2rad(2000)), bool(0.1 < st.saturated_share < 0.3)
    (True, True)
    """
    from imuarray.datasets.segment import segment_static

    start, stop = segment_static(log).dynamic
    if stop - start < 16:
        raise ValueError(f"the log's dynamic phase has {stop - start} samples; "
                         f"motion_statistics needs at least 16")
    part = slice(start, stop)
    axis_valid = log.gyro_axis_valid
    invalid = (~log.gyro_valid[part] if axis_valid is None
               else ~axis_valid[part].all(axis=-1))
    w = _mean_valid(log.gyro[part], log.gyro_valid[part])
    dw = np.linalg.norm(np.diff(w, axis=0), axis=1) / np.diff(log.time[part])
    sf = _mean_valid(log.accel[part], log.accel_valid[part])
    x = np.nan_to_num(sf - np.nanmean(sf, axis=0))
    power = (np.abs(np.fft.rfft(x, axis=0)) ** 2).sum(axis=1)
    f = np.fft.rfftfreq(x.shape[0], 1.0 / log.rate)
    inside = (f >= band[0]) & (f <= band[1])
    lever = _lever_arm_angular_accel(log, part)
    return MotionStatistics(
        duration=float(log.time[stop - 1] - log.time[start]),
        saturated_share=float(invalid.any(axis=1).mean()),
        rate=np.nanpercentile(np.linalg.norm(w, axis=1), [50, 90, 99]),
        angular_accel=np.nanpercentile(dw, [50, 90, 99]),
        accel_norm=np.nanpercentile(np.linalg.norm(sf, axis=1), [1, 50, 99]),
        band_share=float(power[inside].sum() / power[1:].sum()), band=tuple(band),
        lever_arm_angular_accel=np.nanpercentile(lever, [50, 90, 99]),
        lever_arm_burst_share=float(np.mean(lever[np.isfinite(lever)] > 3000.0)))


def _lever_arm_angular_accel(log, part):
    """``|ω̇|`` (rad/s²) of every sample of ``part`` that the accelerometers
    determine, at the board's nominal layout with unit intrinsics."""
    from imuarray.fusion.motion import estimate_motion

    # the noise levels only weigh the accelerometers against the gyroscopes
    # (ω̇ comes from the accelerometers alone): the MIMU4444's, per sample
    m = estimate_motion(log.accel[part], log.gyro[part], log.board.positions,
                        accel_std=0.04, gyro_std=0.0035, accel_valid=log.accel_valid[part],
                        gyro_valid=log.gyro_valid[part])
    return np.linalg.norm(m.dw, axis=1)
