"""Benchmark of the per-sample motion estimator with read-out timing.

32 accelerometer + 32 gyroscope triads (a chip each, the MIMU4444 layout),
100,000 samples of the timed model (a sawtooth age per chip spanning 1 ms,
an accelerometer lag of 1.45 ms, a rate of the specific force per sample),
run side by side in one process with BLAS held at one thread:

- ``estimate_motion`` without timing (its covariances left unread);
- ``estimate_motion(..., delay=τ, lag=c)`` with the ages as given
  (``remainder_std=None``) and with a remainder per age
  (``remainder_std=0.06 ms``), ``timed_iterations`` rounds each (at most:
  ``estimate_motion`` passes the allowance
  ``fusion.timed_motion.MOTION_TOL``); the timed estimate starts from the
  one without timing, whose time it includes;
- the same two with the timed solve in numpy (the reference of the compiled
  loop, and the path without numba), unless ``--no-numpy``; the largest
  difference of ω̇ between the two is printed;
- the timed variants run with ``estimate_motion``'s default threads (the
  cores this process may use, at most 4); with ``--workers N`` (default 1)
  where that differs, also on ``N`` threads (``estimate_motion(...,
  workers=N)``);
- with ``--baseline REV``, the same two with the timed solve of the commit
  ``REV`` (its ``fusion/timed_motion.py``, ``_timed_kernels.py`` and
  ``_timed_steps.py``, read with ``git show`` and compiled here, not cached
  on disk) in place of this tree's, so that a change of the solve is timed
  before and after in one process; the largest differences of z (in units
  of each column's largest value and of each unknown's σ, the baseline's
  Gauss–Newton information at its fitted ages) and of the ages (also in
  units of the remainder's prior σ) between the two are printed.

``--convergence`` instead runs the compiled timed solve (remainder 0.06 ms)
from the start ``estimate_motion`` gives it for a range of rounds and
Gauss–Newton steps per round, against a reference of many rounds: the RMS
and largest change of every unknown in units of its σ (the reference's
Gauss–Newton information), the RMS change of ε against its prior σ, and the
cost.

Wall and CPU times are medians over ``--repeat`` runs; the variants
alternate within each repeat, so a change of the machine's load hits all.
Also: the RMS error of ω̇ against the truth for each variant.

    nice python benchmarks/bench_timed_motion.py --repeat 3   # full size
    nice python benchmarks/bench_timed_motion.py --quick           # 10,000 samples
    nice python benchmarks/bench_timed_motion.py --convergence     # rounds and steps
    nice python benchmarks/bench_timed_motion.py --no-numpy --baseline main
"""

import argparse
import functools
import os
import statistics
import subprocess
import sys
import time
import types
from unittest import mock

import numpy as np

from imuarray.fusion import timed_motion as tm
from imuarray.fusion._threads import one_blas_thread
from imuarray.fusion.model import accel_timed, gyro_timed, readout_delay
from imuarray.fusion.motion import estimate_motion


def layout32():
    i = np.arange(32)
    d = 6.3e-3
    return np.stack([(i // 8 - 1.5) * d, np.array([0.5, 1.5, -1.5, -0.5])[(i // 2) % 4] * d,
                     np.where(i % 2 == 0, 1e-3, -1e-3)], axis=1)


def timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def numpy_solve(fn):
    """``fn`` with the timed solve in numpy (its compiled loop switched off)."""
    def run():
        with mock.patch.object(tm, "_compiled", lambda: None):
            return fn()
    return run


def baseline_solve(rev):
    """The timed solve of commit ``rev`` as a module (its ``with_timing``,
    ``timed_motion``, ...), with its own compiled loop (compiled here, not
    cached on disk)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    mods = {}
    for name in ("_timed_steps", "_timed_kernels", "timed_motion"):
        src = subprocess.run(["git", "-C", root, "show", f"{rev}:fusion/{name}.py"], check=True,
                             capture_output=True, text=True).stdout
        src = (src.replace("cache=True", "cache=False")
               .replace("from imuarray.fusion._timed_steps import",
                        "from baseline_timed_steps import")
               .replace("from imuarray.fusion import _timed_kernels as kern",
                        "import baseline_timed_kernels as kern")
               .replace("from imuarray.fusion import _timed_kernels",
                        "import baseline_timed_kernels as _timed_kernels"))
        mod = types.ModuleType(f"baseline{name}" if name[0] == "_" else f"baseline_{name}")
        mod.__file__ = f"{rev}:fusion/{name}.py"
        sys.modules[mod.__name__] = mod
        exec(compile(src, mod.__file__, "exec"), mod.__dict__)
        mods[name] = mod
    return mods["timed_motion"]


def with_baseline(base, fn):
    """``fn`` with ``estimate_motion``'s timed solve taken from ``base``."""
    def run():
        with mock.patch.object(tm, "with_timing", base.with_timing):
            return fn()
    return run


def sigma_of(out, ya, yg, r, sa, sg, lag):
    """σ of every unknown (n, 15) given the ages of ``out`` (a Motion with
    timing), from the Gauss–Newton information of the timed model."""
    n = ya.shape[0]
    z = np.concatenate([out.s, out.w, out.dw, out.sdot, out.dw_gyro], axis=1)
    H = tm.timed_information(ya, yg, z=z, delay=out.delay, lag=lag, **array_args(r, sa, sg, n))
    H += np.eye(15)[None] * (1e-12 * np.diagonal(H, axis1=1, axis2=2)[:, None, :] + 1e-300)
    return np.sqrt(np.diagonal(np.linalg.inv(H), axis1=1, axis2=2))


def _patched(obj, name, value, fn):
    with mock.patch.object(obj, name, value):
        return fn()


def array_args(r, sa, sg, n):
    """The array arguments of the timed solve for identity gains, no biases."""
    K = r.shape[0]
    eye = np.tile(np.eye(3), (K, 1, 1))
    return dict(ops=tm.timed_operators(r, eye, np.full(K, sa), eye, np.full(K, sg)),
                accel_valid=np.ones((n, K), bool), gyro_valid=np.ones((n, K), bool),
                accel_bias=np.zeros((K, 3)), gyro_bias=np.zeros((K, 3)),
                accel_std=np.full(K, sa), gyro_std=np.full(K, sg))


def convergence(ya, yg, r, sa, sg, tau, lag, rounds, steps):
    """Change of the timed solve's unknowns with its rounds and steps, in σ."""
    n, K = tau.shape
    plain = estimate_motion(ya, yg, r, accel_std=sa, gyro_std=sg)
    args = array_args(r, sa, sg, n)
    z0 = np.concatenate([plain.s, plain.w, plain.dw, 0 * plain.s, plain.dw], axis=1)
    kw = dict(z=z0, eps=np.zeros((n, K)), sawtooth=tau, lag=lag, remainder_std=0.06e-3,
              period=1e-3, **args)
    ref = tm.timed_motion(ya, yg, iterations=64, gauss_newton_steps=2, **kw)
    H = tm.timed_information(ya, yg, z=ref.z, delay=tau + ref.eps, lag=lag, **args)
    H += np.eye(15)[None] * (1e-12 * np.diagonal(H, axis1=1, axis2=2)[:, None, :] + 1e-300)
    sig = np.sqrt(np.diagonal(np.linalg.inv(H), axis1=1, axis2=2))
    print(f"timed solve, {K} + {K} triads x {n} samples, remainder 0.06 ms, from the motion "
          f"without timing; reference 64 rounds x 2 steps, cost {ref.cost:.6e}")
    print("  rounds steps  |Δz|/σ RMS: s, ω, ω̇, ṡ, ω̇_g             max |Δz|/σ  Δε/0.06ms RMS"
          "  cost/ref − 1  time (s)")
    for st in steps:
        for it in rounds:
            t0 = time.perf_counter()
            out = tm.timed_motion(ya, yg, iterations=it, gauss_newton_steps=st, **kw)
            dt = time.perf_counter() - t0
            d = (out.z - ref.z) / sig
            rms = [np.sqrt(np.mean(d[:, i:i + 3] ** 2)) for i in range(0, 15, 3)]
            de = np.sqrt(np.mean((tm.remainder(out.eps - ref.eps, 1e-3) / 0.06e-3) ** 2))
            print(f"  {it:6d} {st:5d}  " + " ".join(f"{x:7.1e}" for x in rms)
                  + f"  {np.abs(d).max():9.2e}   {de:9.2e}   {out.cost / ref.cost - 1:11.3e}"
                  f"   {dt:6.2f}")
    print("one Gauss–Newton step a round against two, from the same start (σ of the two-step "
          "result's information):")
    for rs in (0.06e-3, None):
        kw["remainder_std"] = rs
        for it in rounds[1:4]:
            a = tm.timed_motion(ya, yg, iterations=it, gauss_newton_steps=2, **kw)
            b = tm.timed_motion(ya, yg, iterations=it, gauss_newton_steps=1, **kw)
            H = tm.timed_information(ya, yg, z=a.z, delay=tau + a.eps, lag=lag, **args)
            H += np.eye(15)[None] * (1e-12 * np.diagonal(H, axis1=1, axis2=2)[:, None, :]
                                     + 1e-300)
            d = (b.z - a.z) / np.sqrt(np.diagonal(np.linalg.inv(H), axis1=1, axis2=2))
            print(f"  remainder {'as given' if rs is None else f'{rs * 1e3:.2f} ms'}, {it} rounds: "
                  f"|Δz|/σ RMS {np.sqrt(np.mean(d ** 2)):.2e}, max {np.abs(d).max():.2e}; "
                  f"ε within {np.abs(b.eps - a.eps).max():.1e} s; cost {b.cost / a.cost - 1:.1e}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--iterations", type=int, default=4, help="timed_iterations")
    ap.add_argument("--no-numpy", action="store_true", help="skip the numpy timed solve")
    ap.add_argument("--convergence", action="store_true")
    ap.add_argument("--baseline", metavar="REV", help="also time the timed solve of commit REV")
    ap.add_argument("--workers", type=int, default=1,
                    help="also time the loop on N threads (where not the default)")
    args = ap.parse_args()
    n = 10_000 if args.quick else 100_000
    rng = np.random.default_rng(0)
    r = layout32()
    K = r.shape[0]
    sa, sg, lag = 0.04, np.deg2rad(0.2), 1.45e-3
    w = rng.normal(size=(n, 3))
    w *= np.deg2rad(rng.uniform(10, 2000, size=(n, 1))) / np.linalg.norm(w, axis=1, keepdims=True)
    dw, s = 300 * rng.normal(size=(n, 3)), 10 * rng.normal(size=(n, 3))
    sd, dwg = 2000 * rng.normal(size=(n, 3)), dw + 100 * rng.normal(size=(n, 3))
    t = np.arange(n) / 62.5
    tau = readout_delay(t, rng.uniform(0, 1, K), rng.uniform(-2.6, 1.1, K), period=1e-3)
    eps = rng.normal(0, 0.06e-3, (n, K))
    ya = accel_timed(s, w, dw, sd, r, tau + eps) + sa * rng.normal(size=(n, K, 3))
    yg = gyro_timed(w, dwg, tau + eps, lag) + sg * rng.normal(size=(n, K, 3))
    if args.convergence:
        with one_blas_thread():
            convergence(ya, yg, r, sa, sg, tau, lag, (1, 2, 3, 4, 6, 8, 16), (1, 2, 3))
        return
    variants = {
        "without timing": lambda: estimate_motion(ya, yg, r, accel_std=sa, gyro_std=sg),
        "timing, ages as given": lambda: estimate_motion(
            ya, yg, r, accel_std=sa, gyro_std=sg, delay=tau, lag=lag, remainder_std=None,
            timed_iterations=args.iterations),
        "timing, remainder 0.06 ms": lambda: estimate_motion(
            ya, yg, r, accel_std=sa, gyro_std=sg, delay=tau, lag=lag, remainder_std=0.06e-3,
            timed_iterations=args.iterations),
    }
    if not args.no_numpy:
        variants["timing, ages as given, numpy"] = numpy_solve(variants["timing, ages as given"])
        variants["timing, remainder, numpy"] = numpy_solve(variants["timing, remainder 0.06 ms"])
    pairs = [("timing, ages as given", "timing, ages as given, numpy"),
             ("timing, remainder 0.06 ms", "timing, remainder, numpy")]
    warm = [lambda rs=rs: tm.timed_motion(ya[:8], yg[:8], z=np.zeros((8, 15)),
                                          eps=np.zeros((8, K)), sawtooth=tau[:8], lag=lag,
                                          remainder_std=rs, period=1e-3,
                                          **array_args(r, sa, sg, 8)) for rs in (None, 1e-4)]
    from imuarray.fusion._threads import available_cores

    default_threads = available_cores(4)
    print(f"estimate_motion's default threads here: {default_threads}")
    if args.workers != default_threads:
        threaded = functools.partial(tm.timed_motion, workers=args.workers)
        for a, rs in (("timing, ages as given", None), ("timing, remainder 0.06 ms", 0.06e-3)):
            b = f"{a}, {args.workers} threads"
            variants[b] = (lambda rs_: lambda: estimate_motion(
                ya, yg, r, accel_std=sa, gyro_std=sg, delay=tau, lag=lag, remainder_std=rs_,
                timed_iterations=args.iterations, workers=args.workers))(rs)
            pairs.append((a, b))
        warm.append(lambda: threaded(ya[:64], yg[:64], z=np.zeros((64, 15)),
                                     eps=np.zeros((64, K)), sawtooth=tau[:64], lag=lag,
                                     remainder_std=None, period=1e-3,
                                     **array_args(r, sa, sg, 64)))
    warm.append(lambda: estimate_motion(ya[:64], yg[:64], r, accel_std=sa, gyro_std=sg,
                                        delay=tau[:64], lag=lag, remainder_std=1e-4))
    base = None
    if args.baseline:
        base = baseline_solve(args.baseline)
        for a in ("timing, ages as given", "timing, remainder 0.06 ms"):
            variants[f"{a}, {args.baseline}"] = with_baseline(base, variants[a])
            pairs.append((a, f"{a}, {args.baseline}"))
        warm += [with_baseline(base, lambda rs=rs: estimate_motion(
            ya[:64], yg[:64], r, accel_std=sa, gyro_std=sg, delay=tau[:64], lag=lag,
            remainder_std=rs)) for rs in (None, 1e-4)]
    for w in warm:
        w()
    print(f"timed solve: {'compiled (numba), compiled before timing' if tm._compiled() else 'numpy'}"
          f"{', lanes ' + str(tm._compiled().LANES) if tm._compiled() else ''}")
    times = {k: [] for k in variants}
    out = {}
    with one_blas_thread():
        for _ in range(args.repeat):
            for k, fn in variants.items():
                out[k], *tt = timed(fn)
                times[k].append(tt)
    load = os.getloadavg()[0]
    print(f"estimate_motion, {K} accel + {K} gyro triads x {n} samples, one BLAS thread, "
          f"{args.repeat} runs, timed_iterations={args.iterations}, load average (1 min) at "
          f"the end {load:.1f}:")
    base_w = statistics.median(t[0] for t in times["without timing"])
    base_c = statistics.median(t[1] for t in times["without timing"])
    for k in variants:
        wall = statistics.median(t[0] for t in times[k])
        cpu = statistics.median(t[1] for t in times[k])
        err = np.sqrt(np.nanmean((out[k].dw - dw) ** 2))
        print(f"  {k:44s} median {wall:6.3f} s wall ({wall / base_w:5.2f}x), {cpu:6.3f} s CPU "
              f"({cpu / base_c:5.2f}x); RMS error of ω̇ {err:7.2f} rad/s²")
    for a, b in pairs:
        if b in out:
            wa = statistics.median(t[0] for t in times[a])
            wb = statistics.median(t[0] for t in times[b])
            ca = statistics.median(t[1] for t in times[a])
            cb = statistics.median(t[1] for t in times[b])
            diff = np.nanmax(np.abs(out[a].dw - out[b].dw))
            za = np.concatenate([out[a].s, out[a].w, out[a].dw, out[a].sdot, out[a].dw_gyro], 1)
            zb = np.concatenate([out[b].s, out[b].w, out[b].dw, out[b].sdot, out[b].dw_gyro], 1)
            dz = np.nanmax(np.abs(za - zb) / np.nanmax(np.abs(zb), axis=0))
            de = np.nanmax(np.abs(out[a].delay - out[b].delay))
            print(f"  {b} / {a}: {wb / wa:5.2f}x wall, {cb / ca:5.2f}x CPU; ω̇ differs by at "
                  f"most {diff:.1e} rad/s², z by {dz:.1e} of its column's largest value, the "
                  f"ages by {de:.1e} s")
            if base is not None and b.endswith(f", {args.baseline}"):
                sig = sigma_of(out[b], ya, yg, r, sa, sg, lag)
                d = np.abs(za - zb) / sig
                print("    in units of σ (the baseline's information), largest |Δ|/σ of "
                      "s, ω, ω̇, ṡ, ω̇_g: " + ", ".join(f"{d[:, i:i + 3].max():.1e}"
                                                       for i in range(0, 15, 3))
                      + f"; the ages by {de / 0.06e-3:.1e} of the remainder's prior σ")

if __name__ == "__main__":
    main()
