"""The simulator's mimu4444-handheld regime against the real MIMU4444 runs,
and the simulator's speed with the regime off and on.

Part 1 (statistics): ``motion_statistics`` (the dynamic phase found by
``segment_static``, measured from the readings alone) on the five real runs
(``exp_1`` … ``exp_5`` of ../shared/data/mimu4444 or $IMUARRAY_MIMU4444)
and on five seeded preset logs of the same shape (8 corner IMUs, 20 poses
of 23.5 s with 1.3 s transitions, 600 s: the real runs' layout), plus the share of all moving samples
(``segment_static`` pose −1, transitions included) with a saturated
gyroscope axis, and for the simulated logs the true ``|w|`` and ``|dw|``.

Part 2 (speed): ``simulate`` of the 32-IMU board × 100,000 samples at
62.5 Hz, defaults (regime off: smooth motion, no timing) against
``Regime.preset("mimu4444-handheld")`` (regime on), and the default
100 Hz configuration of ``bench_datasets.py``; median wall time of
``--repeat`` runs, in this process after one warm-up (numba kernels
compiled and cached).

Run: ``nice python benchmarks/bench_simulator_regime.py [--repeat 3] [--skip-speed]``
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import time
from pathlib import Path

import numpy as np

from imuarray.datasets import load_mimu4444, mimu4444, segment_static, simulate
from imuarray.datasets.simulator import Regime, motion_statistics

ROWS = [  # (label, key, unit, format)
    ("dynamic phase length", "duration", "s", "{:.0f}"),
    ("samples with a saturated gyro axis, dynamic phase", "saturated_share", "", "{:.3f}"),
    ("samples with a saturated gyro axis, all moving", "moving_saturated", "", "{:.3f}"),
    ("\\|w\\| p50", "rate_p50", "rad/s", "{:.1f}"),
    ("\\|w\\| p90", "rate_p90", "rad/s", "{:.1f}"),
    ("\\|w\\| p99", "rate_p99", "rad/s", "{:.1f}"),
    ("\\|Δw/Δt\\| p50", "angular_accel_p50", "rad/s²", "{:.0f}"),
    ("\\|Δw/Δt\\| p90", "angular_accel_p90", "rad/s²", "{:.0f}"),
    ("\\|Δw/Δt\\| p99", "angular_accel_p99", "rad/s²", "{:.0f}"),
    ("\\|s\\| p1", "accel_norm_p1", "m/s²", "{:.1f}"),
    ("\\|s\\| p50", "accel_norm_p50", "m/s²", "{:.1f}"),
    ("\\|s\\| p99", "accel_norm_p99", "m/s²", "{:.1f}"),
    ("lever-arm \\|ω̇\\| p50", "lever_p50", "rad/s²", "{:.0f}"),
    ("lever-arm \\|ω̇\\| p90", "lever_p90", "rad/s²", "{:.0f}"),
    ("lever-arm \\|ω̇\\| p99", "lever_p99", "rad/s²", "{:.0f}"),
    ("lever-arm \\|ω̇\\| > 3000 rad/s², share", "lever_burst_share", "", "{:.4f}"),
    ("power of s at 20–31.25 Hz", "band_share", "", "{:.3f}"),
    ("power of s at 20–31.25 Hz, of that above 1 Hz", "band_share_1hz", "", "{:.3f}"),
]
TRUTH_ROWS = [
    ("true \\|w\\| p99, dynamic", "true_rate_p99", "rad/s", "{:.1f}"),
    ("true \\|dw\\| p99, dynamic", "true_dw_p99", "rad/s²", "{:.0f}"),
    ("true \\|dw\\| > 3000 rad/s², share of dynamic samples", "true_dw_3000", "", "{:.3f}"),
]


def data_dir():
    env = os.environ.get("IMUARRAY_MIMU4444")
    path = Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared" / \
        "data" / "mimu4444"
    return path if (path / "exp_1" / "data.bin").exists() else None


def statistics(log):
    st = motion_statistics(log)
    out = {"duration": st.duration, "saturated_share": st.saturated_share,
           "band_share": st.band_share}
    for name, qs in (("rate", (50, 90, 99)), ("angular_accel", (50, 90, 99)),
                     ("accel_norm", (1, 50, 99))):
        out.update({f"{name}_p{q}": float(v) for q, v in zip(qs, getattr(st, name))})
    out.update({f"lever_p{q}": float(v) for q, v in zip((50, 90, 99), st.lever_arm_angular_accel)})
    out["lever_burst_share"] = st.lever_arm_burst_share
    above = motion_statistics(log, band=(1.0, np.inf)).band_share
    out["band_share_1hz"] = st.band_share / above
    seg = segment_static(log)
    moving = seg.pose == -1
    flagged = ~(log.gyro_axis_valid if log.gyro_axis_valid is not None
                else log.gyro_valid[..., None]).all(axis=-1)
    out["moving_saturated"] = float(flagged[moving].any(axis=1).mean())
    if log.truth is not None:
        a, b = seg.dynamic
        w = np.linalg.norm(log.truth.w[a:b], axis=1)
        dw = np.linalg.norm(log.truth.dw[a:b], axis=1)
        out.update(true_rate_p99=float(np.percentile(w, 99)),
                   true_dw_p99=float(np.percentile(dw, 99)),
                   true_dw_3000=float(np.mean(dw > 3000.0)))
    return out


def span(values, fmt):
    v = np.asarray(values)
    return f"{fmt.format(v.min())}–{fmt.format(v.max())} ({fmt.format(np.median(v))})"


def median_time(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), times


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-speed", action="store_true")
    args = ap.parse_args(argv)
    print(f"# {platform.node()} · {platform.processor() or platform.machine()} · "
          f"{os.cpu_count()} CPUs · Python {platform.python_version()} · numpy {np.__version__}")
    print(f"# load average {os.getloadavg()[0]:.2f} at start")
    preset = Regime.preset("mimu4444-handheld")
    shaped = dataclasses.replace(preset, pose_duration=23.5, transition_duration=1.3)
    board8 = mimu4444(corners=True)
    real = []
    where = data_dir()
    if where is None:
        print("# real recordings absent: real column left empty")
    else:
        for k in range(1, 6):
            real.append(statistics(load_mimu4444(where / f"exp_{k}" / "data.bin")))
    sim = [statistics(shaped.simulate(board8, duration=600.0, seed=seed)) for seed in range(5)]
    print("\n| statistic | unit | real exp_1..5: min–max (median) | preset, seeds 0..4 |")
    print("|---|---|---|---|")
    for label, key, unit, fmt in ROWS:
        r = span([x[key] for x in real], fmt) if real else "—"
        print(f"| {label} | {unit} | {r} | {span([x[key] for x in sim], fmt)} |")
    for label, key, unit, fmt in TRUTH_ROWS:
        print(f"| {label} | {unit} | (not observable) | {span([x[key] for x in sim], fmt)} |")
    if args.skip_speed:
        return
    board = mimu4444()
    n = 100_000
    cases = [
        ("regime off: defaults, 62.5 Hz", lambda: simulate(board, duration=n / 62.5, rate=62.5,
                                                           seed=1)),
        ("regime on: mimu4444-handheld", lambda: preset.simulate(board, duration=n / 62.5,
                                                                 seed=1)),
        ("regime on, timing off", lambda: dataclasses.replace(preset, timing=None).simulate(
            board, duration=n / 62.5, seed=1)),
        ("defaults, 100 Hz (bench_datasets.py)", lambda: simulate(board, duration=n / 100.0,
                                                                  rate=100.0, seed=1)),
    ]
    preset.simulate(mimu4444(corners=True), duration=5.0, seed=0)  # warm-up (numba)
    print(f"\n| simulate 32 IMUs × {n:,} samples | median s | runs s |")
    print("|---|---|---|")
    base = None
    for label, fn in cases:
        t, times = median_time(fn, args.repeat)
        base = base or t
        print(f"| {label} | {t:.2f} ({t / base:.1f}×) | "
              f"{', '.join(f'{x:.2f}' for x in times)} |")
    print(f"# load average {os.getloadavg()[0]:.2f} at end")


if __name__ == "__main__":
    main()
