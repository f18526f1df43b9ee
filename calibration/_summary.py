"""The summary table of a :class:`~imuarray.calibration.result.Calibration`
(what ``str(cal)`` prints): positions with σ and deviations, the per-axis
sensing points when the calibration used them, the intrinsics, and the
read-out timing with where its ages came from."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["summary_lines", "intrinsics_rows", "timing_lines", "axis_offsets_line",
           "AGES_HEADINGS"]

#: The heading of the timing block, by where the read-out ages came from
#: (:func:`imuarray.calibration.reading_times.ages_source`); ``{period}`` in ms.
AGES_HEADINGS = {
    "sawtooth": "read-out timing (sawtooth, period {period} ms)",
    "reading_time": "read-out timing (ages from the log's reading instants; sawtooth fitted "
                    "to them for reference, period {period} ms)",
}


def _num(v, fmt):
    """``v`` formatted, or a dash where it is not a number (a σ not estimated)."""
    return format(v, fmt) if np.isfinite(v) else "—".rjust(int(fmt.split(".")[0] or 0))


def timing_lines(tm, source):
    """The timing block: heading with ``c``, then a row per chip.

    Parameters
    ----------
    tm : TimingEstimate
    source : {"sawtooth", "reading_time"}
        Where the ages came from; the σ that were not estimated (NaN) show
        as dashes.

    Returns
    -------
    list of str
    """
    heading = AGES_HEADINGS[source].format(period=f"{tm.period * 1e3:.3g}")
    label = "RMS of the ages about it" if source == "reading_time" else "remainder RMS"
    lines = [f"{heading}: accelerometers lag gyroscopes by c = {tm.lag * 1e3:.3f} "
             f"± {tm.lag_std * 1e3:.3f} ms; {label} {tm.remainder_rms * 1e3:.3f} ms",
             f"{'chip':>4} {'phase':>7} {'±σ':>6}   {'beat Hz':>8} {'±σ mHz':>7}"]
    for k in range(tm.n_chips):
        lines.append(f"{k:>4} {tm.phase[k]:7.4f} {_num(tm.phase_std[k], '6.4f')}   "
                     f"{tm.beat[k]:8.4f} {_num(tm.beat_std[k] * 1e3, '7.2f')}")
    return lines


def axis_offsets_line(offsets, std=None):
    """One line on the per-axis sensing points the calibration used: the
    largest offset of an axis's sensing point from its triad's position
    (which is then the triad's reference point) and the largest σ.

    Parameters
    ----------
    offsets : ndarray, shape (K, 3, 3) — m, ``[triad, board axis, xyz]``
    std : ndarray, shape (K, 3, 3), optional — m

    Returns
    -------
    str

    Examples
    --------
    >>> import numpy as np
    >>> d = np.zeros((2, 3, 3)); d[1, 0] = [6.8e-4, 0, 0]
    >>> print(axis_offsets_line(d, np.full((2, 3, 3), 1.5e-4)))
    axis sensing points: from the board, |δ| up to 0.68 mm (σ up to 0.15 mm)
    """
    text = f"axis sensing points: from the board, |δ| up to " \
           f"{np.linalg.norm(offsets, axis=-1).max() * 1e3:.3g} mm"
    if std is not None:
        text += f" (σ up to {std.max() * 1e3:.3g} mm)"
    return text


def intrinsics_rows(bias, bias_std, gain, scale, unit):
    """One row per triad: bias (times ``scale``, in ``unit``) with σ, gain
    diagonal and largest off-diagonal; empty without intrinsics."""
    if bias is None and gain is None:
        return []
    rows = []
    for i in range(len(bias if bias is not None else gain)):
        parts = [f"{i:>4}"]
        if bias is not None:
            b = " ".join(f"{v * scale:9.4f}" for v in bias[i])
            parts.append(f"bias {b} {unit}")
            if bias_std is not None:
                parts.append("±" + " ".join(f"{v * scale:.2g}" for v in bias_std[i]))
        if gain is not None:
            off = np.abs(gain[i] - np.diag(np.diag(gain[i]))).max()
            parts.append("gain " + " ".join(f"{v:.5f}" for v in np.diag(gain[i]))
                         + f" off {off:.2e}")
        rows.append("   ".join(parts))
    return rows


def summary_lines(cal, ages_source=None):
    """The lines of ``str(cal)``.

    Parameters
    ----------
    cal : Calibration
    ages_source : {"sawtooth", "reading_time"}, optional
        Where the timing's ages came from (default ``"sawtooth"``).

    Returns
    -------
    list of str
    """
    ref = cal.reference
    lines = [
        f"Calibration: model {cal.model}, method {cal.method}, "
        f"{'converged' if cal.converged else 'NOT converged'} after "
        f"{cal.iterations} iterations; σ: {cal.sigma}",
        f"board {cal.board_name}: {cal.n_accel} IMUs, {cal.n_gyro} gyroscopes, "
        f"{cal.n_dynamic} dynamic samples, {cal.n_poses} static poses; positions in "
        f"the board frame relative to index {ref} (indices 0-based)",
        cal.excitation.summary(),
        "",
        f"{'IMU':>4} {'x mm':>9} {'y mm':>9} {'z mm':>9}   {'dx µm':>8} {'dy µm':>8} "
        f"{'dz µm':>8}   {'±σx µm':>7} {'±σy µm':>7} {'±σz µm':>7}   {'rms m/s²':>9}",
    ]
    dev = cal.deviation
    std = cal.position_std
    for k in range(cal.n_accel):
        pos = " ".join(f"{v * 1e3:9.3f}" for v in cal.positions[k])
        if dev is None:
            d = " ".join(f"{'—':>8}" for _ in range(3))
        else:
            d = " ".join(f"{v * 1e6:8.1f}" for v in dev[k])
        s = " ".join(f"{v * 1e6:7.2f}" for v in std[k])
        mark = " (reference)" if k == ref else ""
        lines.append(f"{k:>4} {pos}   {d}   {s}   {cal.residual_rms_accel[k]:9.4f}{mark}")
    if cal.axis_offsets is not None:
        lines += ["", axis_offsets_line(cal.axis_offsets, cal.axis_offset_std)]
    if cal.accel_bias is not None or cal.accel_gain is not None:
        lines += ["", "accelerometer intrinsics (bias m/s², gain diagonal, "
                      "largest |off-diagonal|):"]
        lines += intrinsics_rows(cal.accel_bias, cal.accel_bias_std, cal.accel_gain, 1.0,
                                 "m/s²")
    lines += ["", "gyroscopes (bias °/s, gain diagonal, largest |off-diagonal|, "
                  "residual rms °/s):"]
    deg = 180.0 / math.pi
    rows = intrinsics_rows(cal.gyro_bias, cal.gyro_bias_std, cal.gyro_gain, deg, "°/s")
    for g in range(cal.n_gyro):
        rms = f"   rms {cal.residual_rms_gyro[g] * deg:.4f} °/s"
        lines.append((rows[g] if rows else f"{g:>4}   (no intrinsics)") + rms)
    if cal.timing is not None:
        lines += [""] + timing_lines(cal.timing, ages_source or "sawtooth")
    return lines
