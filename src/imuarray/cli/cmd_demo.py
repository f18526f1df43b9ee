"""``imuarray demo``: simulate a 32-IMU MIMU4444 recording (20 static
poses, then 20 s of hand-held motion), calibrate it with the full model
(positions, gains and biases) and print the estimated positions against
the truth and the bound."""

from __future__ import annotations

import time

import numpy as np

__all__ = ["register", "run"]


def register(subparsers):
    p = subparsers.add_parser("demo", help="simulate a MIMU4444 recording and calibrate it",
                              description=__doc__)
    p.add_argument("--seed", type=int, default=1, help="simulation seed (default 1)")
    p.add_argument("--motion", type=float, default=20.0, help="seconds of motion (default 20)")
    p.add_argument("--rate", type=float, default=100.0, help="sample rate, Hz (default 100)")
    p.add_argument("--corners", action="store_true", help="only the 8 corner IMUs")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args):
    from imuarray.calibration import calibrate, position_crb
    from imuarray.calibration.solvers import truth_in_gauge
    from imuarray.datasets import mimu4444, simulate

    board = mimu4444(corners=args.corners)
    n_poses, pose_s, trans_s = 20, 1.0, 0.5
    duration = n_poses * (pose_s + trans_s) + args.motion
    t0 = time.perf_counter()
    log_ = simulate(board, duration=duration, rate=args.rate, seed=args.seed, n_poses=n_poses,
                    pose_duration=pose_s, transition_duration=trans_s)
    t_sim = time.perf_counter() - t0
    print(f"simulated {board.name}: {board.n_accel} IMUs, {n_poses} static poses + "
          f"{args.motion:g} s of motion at {args.rate:g} Hz ({log_.n_samples} samples, "
          f"{t_sim:.1f} s); true positions off the layout by 0.3 mm (σ), gains by 0.3 %, "
          f"gyro biases by 1 °/s")
    t0 = time.perf_counter()
    cal = calibrate(log_, model="full", progress=not args.no_progress)
    t_cal = time.perf_counter() - t0
    tr = log_.truth
    g = truth_in_gauge(tr.positions, tr.accel_gain, tr.accel_bias, tr.gyro_gain, tr.gyro_bias)
    moving = log_.pose < 0
    crb = position_crb(tr.w[moving], tr.dw[moving], tr.positions, accel_std=tr.accel_std,
                       gyro_std=tr.gyro_std, n_gyro=log_.n_gyro)
    crb_sd = np.sqrt(np.diagonal(crb, axis1=1, axis2=2))
    err = cal.positions - g.r
    nominal_err = cal.nominal_positions - g.r
    print(f"calibrated in {t_cal:.1f} s: {cal.iterations} Gauss–Newton iterations, "
          f"converged={cal.converged}\n")
    print(" IMU  true position (mm)            estimate − truth (µm)     ±σ reported (µm)"
          "      CRB σ (µm)")
    for k in range(board.n_accel):
        p, e, s, c = g.r[k] * 1e3, err[k] * 1e6, cal.position_std[k] * 1e6, crb_sd[k] * 1e6
        print(f"{k:4d}  {p[0]:8.3f} {p[1]:8.3f} {p[2]:7.3f}   {e[0]:7.1f} {e[1]:7.1f} {e[2]:7.1f}"
              f"   {s[0]:6.1f} {s[1]:6.1f} {s[2]:6.1f}   {c[0]:6.1f} {c[1]:6.1f} {c[2]:6.1f}")
    rms = lambda a: float(np.sqrt(np.mean(a[1:] ** 2)))  # noqa: E731 - reference excluded
    print(f"\nposition error RMS {rms(err) * 1e6:.1f} µm (nominal layout: "
          f"{rms(nominal_err) * 1e6:.0f} µm); reported σ RMS {rms(cal.position_std) * 1e6:.1f} µm; "
          f"positions-only CRB σ RMS {rms(crb_sd) * 1e6:.1f} µm (a floor: it knows the gains)")
    print(f"accelerometer gain error max {np.abs(cal.accel_gain - g.Ta).max():.2e}, "
          f"bias error max {np.abs(cal.accel_bias - g.ba).max() * 1e3:.1f} mm/s²; gyroscope bias "
          f"error max {np.rad2deg(np.abs(cal.gyro_bias - g.bg).max()):.4f} °/s")
    return 0 if cal.converged else 1
