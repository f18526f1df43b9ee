"""Where the timed calibrator's error on the simulator's hand-held regime
comes from, case by case, against the truth (60 s records of
``mimu4444-handheld`` with 12 static poses, the 8-IMU corner board, the
default ``calibrate(log, model="full")`` unless a case says otherwise).

Per case and seed: the RMS position error over the 21 non-reference
coordinates (in the calibrator's gauge), the median reported σ, the RMS of
error/σ (1 for an honest σ), the accelerometer and gyroscope misfit the
misfit weights saw (mean whitened squared residual of the moving samples,
``metadata["misfit_weights"]``; 1 is white noise), the share of the power of
``s`` at 20–31.25 Hz (``motion_statistics``) and the estimated lag ``c``.

Cases (``--cases``):

- ``preset``: the regime as it is; ``previous``: its shocks as they were
  before they were matched to the real runs (:data:`PREVIOUS`); from
  ``previous``: ``half``, both shock amplitudes halved; ``rate``, a quarter
  of the shocks; ``lowf``, shocks at 30–100 Hz instead of 60–200 Hz;
  ``lowf_rate``, both;
- ``noshock``: no shocks; every case below is without shocks;
- ``noshock_timing_off``: the read-out timing left out of the simulator
  (every reading at its frame time);
- ``noshock_oracle``: the true reading instants given to the calibrator
  (``ArrayLog.reading_time``: the ages are known, only ``c`` is estimated);
- ``noshock_oracle_fo``: the same, and the readings replaced by the
  calibrator's own first-order timed model (``accel_timed``, ``gyro_timed``)
  of the true motion at the model's reference instant, plus the same noise
  and saturation: what is left is the estimator's own error;
- ``noshock_oracle_fo_quiet``: the same at a tenth of the noise;
- ``noshock_oracle_fo_quiet_passes6``: the same with six correct-and-
  recalibrate timing passes instead of ``TIMING_PASSES``.

``--real``: the misfit of the default calibration of the real runs
(``IMUARRAY_MIMU4444`` or ``--data``).

``--calm SEEDS``: 10 s records of the preset (no static poses beyond the
preset's), the error of the default calibration with ``weights="off"`` with
and without the shocks, and with the weights (what
``tests/test_timing_terms.py`` asserts).

``--passes N --trace CASE``: the positions after every correct-and-
recalibrate timing pass of one case (a real run's name, ``exp_1``, traces
that run), with ``TIMING_PASSES = N``: the change from pass to pass and,
on simulated data, the error.

Usage::

    OPENBLAS_NUM_THREADS=1 python benchmarks/study_timing_bias.py --seeds 0 1 --cases preset noshock
    OPENBLAS_NUM_THREADS=1 python benchmarks/study_timing_bias.py --real exp_1 exp_3
    OPENBLAS_NUM_THREADS=1 python benchmarks/study_timing_bias.py --trace noshock --passes 8 --seeds 0
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
from pathlib import Path

import numpy as np

import imuarray.calibration.timing as timing_module
from imuarray.calibration import calibrate
from imuarray.calibration.solvers import truth_in_gauge
from imuarray.datasets import load_mimu4444, mimu4444
from imuarray.datasets.regime import motion_statistics
from imuarray.datasets.simulator import Regime
from imuarray.fusion.model import accel_physical, accel_timed, gyro_timed

#: The shocks of the preset before its angular bursts were matched to the real
#: runs' lever-arm |ω̇| (benchmarks/RESULTS_simulator_regime.md): one
#: frequency per shock, 60–200 Hz, 3000 rad/s² and 40 m/s².
PREVIOUS = {"shock_angular_accel": 3000.0, "shock_accel": 40.0, "shock_frequency": (60.0, 200.0),
            "shock_accel_frequency": None}
SHOCKS = {"preset": {}, "previous": PREVIOUS,
          "half": {**PREVIOUS, "shock_angular_accel": 1500.0, "shock_accel": 20.0},
          "rate": {**PREVIOUS, "shock_rate": 12.5},
          "lowf": {**PREVIOUS, "shock_frequency": (30.0, 100.0)},
          "lowf_rate": {**PREVIOUS, "shock_frequency": (30.0, 100.0), "shock_rate": 12.5}}
CASES = list(SHOCKS) + ["noshock", "noshock_timing_off", "noshock_oracle", "noshock_oracle_fo",
                        "noshock_oracle_fo_quiet", "noshock_oracle_fo_quiet_passes6"]


def simulated(case, seed):
    """The case's log (with the true reading instants where it says oracle)."""
    base = Regime.preset("mimu4444-handheld")
    shocks = SHOCKS.get(case, {"shock_rate": 0.0})
    noise = 0.1 if "quiet" in case else 1.0
    regime = dataclasses.replace(
        base, n_poses=12, handheld=dataclasses.replace(base.handheld, **shocks),
        timing=None if case.endswith("timing_off") else base.timing,
        accel_noise_density=noise * base.accel_noise_density,
        gyro_noise_density=noise * base.gyro_noise_density)
    log = regime.simulate(mimu4444(corners=True), duration=60.0, seed=seed)
    if "_fo" in case:
        log = first_order_readings(log)
    if "oracle" in case:
        log = log.with_reading_time(log.time[:, None] + log.truth.readout_offset)
    return log


def first_order_readings(log):
    """The log with its noiseless readings replaced by the calibrator's
    first-order timed model of the true motion (noise and saturation kept):
    the model's motion refers to the accelerometers' instant at age 0,
    ``t_i − c``; the ages are the simulator's (``−readout_offset``)."""
    tr = log.truth
    t = log.time
    c = tr.accel_delay
    r = tr.positions - tr.positions[0]

    def at(x):
        return tr.motion.evaluate(np.clip(x, t[0], t[-1]))

    h = 1e-5
    s, w, dw = at(t - c)
    sdot = (at(t - c + h)[0] - at(t - c - h)[0]) / (2 * h)
    ages = -tr.readout_offset
    exact_a = np.stack([accel_physical(*at(t + tr.readout_offset[:, k] - c), r[k:k + 1])[:, 0]
                        for k in range(r.shape[0])], axis=1)
    exact_g = np.stack([at(t + tr.readout_offset[:, k])[1] for k in range(r.shape[0])], axis=1)
    da = accel_timed(s, w, dw, sdot, r, ages) - exact_a
    dg = gyro_timed(w, dw, ages, c) - exact_g
    accel = np.asarray(log.accel, float) + np.einsum("kab,nkb->nka", tr.accel_gain, da)
    gyro = np.asarray(log.gyro, float) + np.einsum("kab,nkb->nka", tr.gyro_gain, dg)
    return log.with_readings(accel=accel, gyro=gyro)


def passes_for(case):
    return 6 if case.endswith("passes6") else timing_module.TIMING_PASSES


def summary(cal, truth):
    e = (cal.positions - truth)[1:].ravel()
    sd = np.sqrt(np.diagonal(cal.position_cov, axis1=1, axis2=2))[1:].ravel()
    m = cal.metadata.get("misfit_weights") or {}
    lag = float("nan") if cal.timing is None else cal.timing.lag * 1e3
    return (f"err {np.sqrt(np.mean(e ** 2)) * 1e6:6.1f} µm  σ {np.median(sd) * 1e6:5.1f} µm  "
            f"err/σ {np.sqrt(np.mean((e / sd) ** 2)):5.2f}  misfit a "
            f"{m.get('accel_misfit', float('nan')):7.1f} g {m.get('gyro_misfit', float('nan')):6.1f}"
            f"  c {lag:.4f} ms")


def run_case(case, seed):
    log = simulated(case, seed)
    band = motion_statistics(log).band_share
    tr = log.truth
    truth = truth_in_gauge(tr.positions, tr.accel_gain, tr.accel_bias, tr.gyro_gain,
                           tr.gyro_bias).r
    saved = timing_module.TIMING_PASSES
    timing_module.TIMING_PASSES = passes_for(case)
    try:
        cal = calibrate(log, model="full")
    finally:
        timing_module.TIMING_PASSES = saved
    print(f"{case:34s} seed {seed}  band {band:.3f}  {summary(cal, truth)}", flush=True)
    if case in SHOCKS:
        off = calibrate(log, model="full", weights="off")
        print(f"{'':34s} weights off   {'':12s}{summary(off, truth)}", flush=True)


def trace(case, seed, passes, data):
    """Positions after every timing pass, with TIMING_PASSES = passes."""
    cmod = sys.modules["imuarray.calibration.calibrate"]
    if case.startswith("exp"):
        log, truth = load_mimu4444(Path(data) / case / "data.bin"), None
    else:
        log = simulated(case, seed)
        tr = log.truth
        truth = truth_in_gauge(tr.positions, tr.accel_gain, tr.accel_bias, tr.gyro_gain,
                               tr.gyro_bias).r
    history = []
    inner = timing_module.calibrate_with_timing

    def recording(log_, first, recalibrate, **kw):
        def again(lg, trim, start=None, final=False, **k):
            out = recalibrate(lg, trim, start=start, final=final, **k)
            history.append((final, np.array(out.positions)))
            return out
        history.append((False, np.array(first.positions)))
        return inner(log_, first, again, **kw)

    saved = timing_module.TIMING_PASSES
    cmod.calibrate_with_timing, timing_module.TIMING_PASSES = recording, passes
    try:
        cal = calibrate(log, model="full")
    finally:
        cmod.calibrate_with_timing, timing_module.TIMING_PASSES = inner, saved
    sd = np.sqrt(np.diagonal(cal.position_cov, axis1=1, axis2=2))[1:].ravel()
    print(f"{case} seed {seed}: {passes} passes, median σ {np.median(sd) * 1e6:.2f} µm "
          f"(the last pass weighted, with the sandwich σ)")
    previous = None
    for j, (final, p) in enumerate(history):
        line = f"  pass {j}{' (last)' if final else ''}:"
        if previous is not None:
            line += f" change {np.sqrt(np.mean((p - previous)[1:] ** 2)) * 1e6:7.2f} µm"
        if truth is not None:
            e = (p - truth)[1:].ravel()
            line += (f"  err {np.sqrt(np.mean(e ** 2)) * 1e6:7.2f} µm"
                     f"  err/σ {np.sqrt(np.mean((e / sd) ** 2)):.2f}")
        print(line, flush=True)
        previous = p


def calm_ratio(seed):
    """Errors (µm) of 10 s records of the preset with and without shocks."""
    base = Regime.preset("mimu4444-handheld")
    calm = dataclasses.replace(base, handheld=dataclasses.replace(base.handheld, shock_rate=0.0))
    out = {}
    for name, regime in (("shocks", base), ("calm", calm)):
        log = regime.simulate(mimu4444(corners=True), duration=10.0, seed=seed)
        tr = log.truth
        g = truth_in_gauge(tr.positions, tr.accel_gain, tr.accel_bias, tr.gyro_gain,
                           tr.gyro_bias).r
        for weights in (("off", "auto") if name == "shocks" else ("off",)):
            cal = calibrate(log, model="full", weights=weights)
            d = (cal.positions - cal.positions[0]) - (g - g[0])
            out[f"{name}, weights {weights}"] = float(np.sqrt(np.mean(d[1:] ** 2)) * 1e6)
    ratio = out["shocks, weights off"] / out["calm, weights off"]
    print(f"seed {seed}: " + ", ".join(f"{k} {v:.1f} µm" for k, v in out.items())
          + f"; ratio {ratio:.2f}", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", nargs="+", default=CASES, choices=CASES)
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--real", nargs="*", help="real runs (exp_1 ...): their misfit")
    ap.add_argument("--trace", help="a case or a real run: the positions pass by pass")
    ap.add_argument("--passes", type=int, default=8)
    ap.add_argument("--calm", nargs="+", type=int, help="seeds of the 10 s shock/calm records")
    ap.add_argument("--data", default=os.environ.get("IMUARRAY_MIMU4444",
                                                     str(Path(__file__).resolve().parents[2]
                                                         / "shared" / "data" / "mimu4444")))
    a = ap.parse_args()
    print(f"# {platform.node()} {platform.machine()}, Python {platform.python_version()}, "
          f"numpy {np.__version__}, load {os.getloadavg()[0]:.1f}", flush=True)
    if a.calm:
        for seed in a.calm:
            calm_ratio(seed)
        return
    if a.trace:
        for seed in a.seeds:
            trace(a.trace, seed, a.passes, a.data)
        return
    if a.real is not None:
        for run in a.real:
            cal = calibrate(load_mimu4444(Path(a.data) / run / "data.bin"), model="full")
            m = cal.metadata.get("misfit_weights") or {}
            print(f"{run}: misfit a {m.get('accel_misfit', float('nan')):.1f} "
                  f"g {m.get('gyro_misfit', float('nan')):.1f}  c {cal.timing.lag * 1e3:.4f} ms",
                  flush=True)
        return
    for case in a.cases:
        for seed in a.seeds:
            run_case(case, seed)


if __name__ == "__main__":
    main()
