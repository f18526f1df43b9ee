"""The read-out timing of a simulated array: every chip's registers updated
on its own free-running clock and read in turn by the host
(:class:`ReadoutTiming`, the ``timing`` option of
:func:`imuarray.datasets.simulator.simulate`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imuarray.fusion._checks import nonnegative

__all__ = ["ReadoutTiming"]


@dataclass(frozen=True)
class ReadoutTiming:
    """Per-chip read-out timing of an array whose chips update their output
    registers on free-running clocks and are read in turn by the host.

    The estimate of a calibration (:class:`imuarray.calibration.TimingEstimate`)
    uses the *age* of a reading instead (``t_i − τ``): ``ν ↦ −ν``, ``φ ↦ −φ``,
    the same accelerometer delay ``c``.

    Chip ``k``'s gyroscope reads the motion at ``t_i + τ_k(i)`` and its
    accelerometer at ``t_i + τ_k(i) − accel_delay``, with::

        τ_k(i) = period · frac(θ_k(t_i)) + ε_k(i),
        θ_k(t) = φ_k + ∫₀ᵗ ν_k(t') dt',

    ``φ_k`` uniform in [0, 1), ``ν_k(0)`` uniform in ``beat_range``,
    ``ν_k(t)`` a random walk of ``beat_drift`` Hz/√s, and ``ε`` white with
    std ``jitter`` (clipped at ±6σ, so that every instant stays within
    ``period + 6·jitter + |accel_delay|`` of its frame). The default drift moves ``ν`` by about 2e-4 Hz and the
    phase by about 0.1 cycle over a 10-minute run (std), so that one phase
    and one beat frequency per chip describe a run, as on the MIMU4444. A register updated at ~1 kHz and read at 62.5 Hz gives
    ``period`` ≈ 1 ms and a beat ``ν_k`` of a few hertz.

    Parameters
    ----------
    period : float — P, s (0: no sawtooth)
    beat_range : tuple of float — (low, high) Hz
    beat_drift : float — Hz/√s
    jitter : float — s
    accel_delay : float — c, s (the accelerometers read that much earlier)

    Examples
    --------
    >>> ReadoutTiming().period, ReadoutTiming().accel_delay
    (0.001, 0.0015)
    """

    period: float = 1e-3
    beat_range: tuple = (-2.6, 1.1)
    beat_drift: float = 1e-5
    jitter: float = 0.06e-3
    accel_delay: float = 1.5e-3

    def __post_init__(self):
        for name in ("period", "beat_drift", "jitter"):
            nonnegative(getattr(self, name), f"ReadoutTiming.{name}")
        if not np.isfinite(self.accel_delay):
            raise ValueError(f"ReadoutTiming.accel_delay must be finite; got {self.accel_delay}")
        lo, hi = self.beat_range
        if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
            raise ValueError(f"ReadoutTiming.beat_range must be (low, high) Hz with "
                             f"low <= high; got {self.beat_range}")
        if self.period + 6 * self.jitter + abs(self.accel_delay) > 0.02:
            raise ValueError("ReadoutTiming offsets beyond 20 ms are not a read-out delay; "
                             "lower period, jitter or accel_delay")

    @property
    def is_zero(self):
        """True when every reading falls on its frame's time."""
        return self.period == 0 and self.jitter == 0 and self.accel_delay == 0

    def draw(self, rng, n, K, rate):
        """Offsets ``τ`` (n, K) s, phases ``φ`` (K,), beat frequencies ``ν(0)`` (K,) Hz."""
        phase = rng.uniform(0.0, 1.0, K)
        beat = rng.uniform(*self.beat_range, K)
        dt = 1.0 / rate
        nu = beat + self.beat_drift * np.sqrt(dt) * np.cumsum(rng.standard_normal((n, K)),
                                                              axis=0)
        theta = phase + np.concatenate([np.zeros((1, K)), np.cumsum(nu[:-1], axis=0) * dt])
        white = np.clip(rng.standard_normal((n, K)), -6.0, 6.0)  # bounded: ±6σ
        tau = self.period * (theta % 1.0) + self.jitter * white
        return tau, phase, beat

    def as_dict(self):
        """The parameters as plain JSON values."""
        return {"period": float(self.period), "beat_range": [float(v) for v in self.beat_range],
                "beat_drift": float(self.beat_drift), "jitter": float(self.jitter),
                "accel_delay": float(self.accel_delay)}
