"""Read-out timing on the real MIMU4444 runs: the default ``calibrate(log,
model="full")`` (read-out timing on where identifiable) against
``timing="off"`` (and, where the library has them, ``axis_offsets="off",
weights="off"``: the calibration without the real board's terms), side by
side in one process.

For each of the five runs ``../shared/data/mimu4444/exp_{1..5}/data.bin``:
time per run (wall and CPU) and the ratio default / ``timing="off"``,
residual RMS, the fitted lag ``c`` and beat frequencies with σ; over the
runs: the run-to-run std of each of the 21 relative position coordinates
(median, RMS, max), the reported σ (RMS over runs) and σ/scatter, and the
beat frequencies' run-to-run spread after the common per-run shift (host
clock) is removed.

``--baseline REV`` also calibrates every run with the library of the git
revision ``REV`` (exported from git into a temporary directory, imported
with ``PYTHONPATH``): each run in two fresh processes, this revision's and
the baseline's, one after the other (the order alternating from run to run),
each warmed up before the timing (the compiled timed solve loaded, scipy
imported); the report adds both revisions' times and ratios side by side and
how far this revision's results lie from the baseline's (positions, σ, lag,
beats, phases).

Usage (from the repository root; heavy, run under nice with one BLAS thread)::

    OPENBLAS_NUM_THREADS=1 nice -n 15 python benchmarks/bench_timing_real.py --json out.json
    ... bench_timing_real.py --trim 2        # both variants with trim=2
    ... bench_timing_real.py --runs 1 3 --baseline main
    ... bench_timing_real.py --baseline main --prime --repeat 3   # the acceptance figure

``--prime`` calibrates each run once in both modes before the timing (the
imports and compiled kernels then count in neither); ``--repeat N`` times
the two modes in turn N times (medians). Besides the CPU time
(``process_time``, user and kernel) the report gives the user CPU
(``getrusage``): on a virtual machine the kernel's page faults for the
calibration's large temporaries vary from call to call. ``--pass-tol X``
sets ``calibrate``'s ``PASS_TOL`` for this revision (a study of that
setting).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tarfile
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("IMUARRAY_MIMU4444", ROOT.parent / "shared" / "data" / "mimu4444"))
MODES = ("off", "auto")


def scatter(P, S):
    rel = P[:, 1:].reshape(len(P), -1)
    sd = rel.std(axis=0, ddof=1)
    sig = np.sqrt(np.mean(S[:, 1:].reshape(len(S), -1) ** 2, axis=0))
    ratio = sig / sd
    return {"median_um": float(np.median(sd) * 1e6), "rms_um": float(np.sqrt(np.mean(sd ** 2)) * 1e6),
            "max_um": float(sd.max() * 1e6), "sigma_median_um": float(np.median(sig) * 1e6),
            "sigma_over_scatter_median": float(np.median(ratio)),
            "sigma_over_scatter_rms": float(np.sqrt(np.mean(sig ** 2) / np.mean(sd ** 2))),
            "within_2x": int(np.sum((ratio > 0.5) & (ratio < 2))),
            "per_coordinate_um": (sd * 1e6).round(1).tolist()}


def _warm_up(log_, cal):
    """Load what the first timed calibration of a process would otherwise
    load inside the timing: the compiled timed solve (from numba's cache)
    and scipy.optimize (the timing's σ)."""
    try:
        import scipy.optimize  # noqa: F401
        from imuarray.calibration import timing as tmod

        rng = np.random.default_rng(0)
        n, K = 64, log_.n_accel
        pb = tmod.TimingData(np.arange(n) / 62.5, rng.normal(size=(n, K, 3)),
                             rng.normal(size=(n, K, 3)), np.ones((n, K), bool),
                             np.ones((n, K), bool), np.asarray(cal.accel_gain),
                             np.asarray(cal.accel_bias), np.asarray(cal.gyro_gain),
                             np.asarray(cal.gyro_bias), cal.positions, cal.accel_std,
                             cal.gyro_std)
        tmod.timed_motion(pb, rng.normal(size=(n, 15)), np.zeros((n, K)),
                          np.full((n, K), 5e-4), 1.5e-3, 6e-5, period=1e-3, iterations=1)
    except Exception as e:  # an older revision without these helpers: no warm-up
        print(f"no warm-up ({type(e).__name__}: {e})", file=sys.stderr)


def _one(log_, trim, mode, bare):
    from imuarray.calibration import calibrate

    r0 = resource.getrusage(resource.RUSAGE_SELF)
    t0, c0 = time.perf_counter(), time.process_time()
    cal = calibrate(log_, model="full", trim=trim, timing=mode,
                    **(bare if mode == "off" else {}))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    return cal, wall, cpu, r1.ru_utime - r0.ru_utime


def measure(run, trim, *, warm_up=False, prime=False, repeat=1):
    """Both calibrations of one run: per mode wall and CPU seconds, residual
    RMS, positions and σ (m), and the timing's fields.

    Times: wall, CPU (``process_time``, all threads, user and system) and
    user CPU (``getrusage``).

    ``prime``: each mode calibrated once, untimed, before the timing (every
    lazy import, numba's cached kernels and the caches of numpy loaded in
    this process, so that neither mode's time holds them). ``repeat``: the
    modes timed in turn that many times; the times are the medians, with
    every repetition's in ``cpu_all``, ``wall_all``."""
    from imuarray.calibration import calibrate
    from imuarray.datasets import load_mimu4444

    import inspect

    log_ = load_mimu4444(DATA / f"exp_{run}" / "data.bin")
    # "off": the calibration without any of the real board's terms (where
    # the library has per-axis offsets and misfit weights, without them too)
    bare = {k: "off" for k in ("axis_offsets", "weights")
            if k in inspect.signature(calibrate).parameters}
    if prime:
        for mode in MODES:
            _one(log_, trim, mode, bare)
    row = {}
    times = {mode: [] for mode in MODES}
    for rep in range(repeat):
        for mode in MODES:
            cal, wall, cpu, user = _one(log_, trim, mode, bare)
            times[mode].append((wall, cpu, user))
            if warm_up and mode == "off" and rep == 0 and not prime:
                _warm_up(log_, cal)
            if rep == repeat - 1:
                row[mode] = _fields(cal)
    for mode in MODES:
        wall, cpu, user = np.array(times[mode]).T
        row[mode].update(seconds=float(np.median(wall)), cpu_seconds=float(np.median(cpu)),
                         user_seconds=float(np.median(user)), cpu_min=float(cpu.min()),
                         wall_all=wall.round(3).tolist(), cpu_all=cpu.round(3).tolist(),
                         user_all=user.round(3).tolist())
    return row


def _fields(cal):
    """What the report keeps of one calibration."""
    out = {"accel_rms": float(np.sqrt(np.mean(cal.residual_rms_accel ** 2))),
           "gyro_rms_deg": float(np.rad2deg(np.sqrt(np.mean(cal.residual_rms_gyro ** 2)))),
           "positions": cal.positions.tolist(),
           "position_std": cal.position_std.tolist()}
    if cal.timing is not None:
        tm = cal.timing
        out.update(lag_ms=tm.lag * 1e3, lag_std_ms=tm.lag_std * 1e3,
                   beat=tm.beat.tolist(), beat_std=tm.beat_std.tolist(),
                   phase=tm.phase.tolist(), phase_std=tm.phase_std.tolist(),
                   remainder_rms_ms=tm.remainder_rms * 1e3, explained=tm.explained)
    return out


def _export(rev, into):
    """The package of git revision ``rev`` laid out for ``PYTHONPATH`` under
    ``into`` (the subpackages where ``pyproject.toml``'s package-dir puts
    them); returns the directory to put on the path."""
    src = Path(into) / "src"
    src.mkdir()
    tar = Path(into) / "rev.tar"
    with open(tar, "wb") as f:
        subprocess.run(["git", "-C", str(ROOT), "archive", rev], stdout=f, check=True)
    with tarfile.open(tar) as t:
        t.extractall(src, filter="data")
    dirs = tomllib.loads((src / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    pkg = Path(into) / "pkg"
    for name, d in sorted(dirs.items(), key=lambda kv: kv[0].count(".")):
        (pkg / name.replace(".", "/")).parent.mkdir(parents=True, exist_ok=True)
        os.rename(src / d, pkg / name.replace(".", "/"))
    return pkg


def _in_process(run, trim, path, prime=False, repeat=1):
    """:func:`measure` of ``run`` in a fresh process, with ``path`` first on
    ``PYTHONPATH`` (None: the installed package)."""
    env = dict(os.environ)
    if path is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(path)] + [p for p in [env.get("PYTHONPATH")] if p])
    with tempfile.NamedTemporaryFile(suffix=".json") as f:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", str(run), "--json", f.name]
        if trim is not None:
            cmd += ["--trim", str(trim)]
        cmd += ["--repeat", str(repeat)] + (["--prime"] if prime else [])
        subprocess.run(cmd, env=env, check=True, cwd=tempfile.gettempdir())
        return json.loads(Path(f.name).read_text())


def _summary(rows, label):
    out = {}
    for mode in MODES:
        P = np.array([r[mode]["positions"] for r in rows])
        S = np.array([r[mode]["position_std"] for r in rows])
        if len(rows) > 1:
            out[mode] = scatter(P, S)
            print(label, mode, json.dumps({k: v for k, v in out[mode].items() if k != "per_coordinate_um"}))
    auto = [r["auto"] for r in rows]
    if len(rows) > 1 and all("beat" in a for a in auto):
        nu = np.array([a["beat"] for a in auto])
        nsd = np.array([a["beat_std"] for a in auto])
        shift = np.median(nu - np.median(nu, axis=0), axis=1)
        spread = (nu - shift[:, None]).std(axis=0, ddof=1)
        out["beat"] = {"common_shift_hz": shift.tolist(), "spread_after_shift_hz": spread.tolist(),
                       "sigma_rms_hz": np.sqrt(np.mean(nsd ** 2, axis=0)).tolist()}
        lag = np.array([a["lag_ms"] for a in auto])
        out["lag"] = {"mean_ms": float(lag.mean()), "std_ms": float(lag.std(ddof=1)),
                      "sigma_rms_ms": float(np.sqrt(np.mean([a["lag_std_ms"] ** 2 for a in auto])))}
        print(label, "beat", json.dumps(out["beat"]), f"\n{label} lag", json.dumps(out["lag"]))
    ratio = np.array([[r["auto"][k] / r["off"][k] for k in ("seconds", "cpu_seconds")] for r in rows])
    out["ratio"] = {"wall": ratio[:, 0].tolist(), "cpu": ratio[:, 1].tolist(),
                    "median_wall": float(np.median(ratio[:, 0])),
                    "median_cpu": float(np.median(ratio[:, 1]))}
    print(label, "default / timing='off': wall", np.round(ratio[:, 0], 2).tolist(),
          f"(median {np.median(ratio[:, 0]):.2f}), CPU", np.round(ratio[:, 1], 2).tolist(),
          f"(median {np.median(ratio[:, 1]):.2f})")
    if all("user_seconds" in r["off"] for r in rows):
        # user CPU only: without the kernel's time (on a virtual machine its
        # page faults for the large temporaries vary from call to call)
        ru = np.array([r["auto"]["user_seconds"] / r["off"]["user_seconds"] for r in rows])
        out["ratio"].update(user=ru.tolist(), median_user=float(np.median(ru)))
        print(label, "default / timing='off', user CPU", np.round(ru, 2).tolist(),
              f"(median {np.median(ru):.2f})")
    if all("cpu_min" in r["off"] for r in rows):
        # the least disturbed repetition of each mode (on a shared machine
        # other jobs only add to a CPU time)
        rmin = np.array([r["auto"]["cpu_min"] / r["off"]["cpu_min"] for r in rows])
        out["ratio"].update(cpu_of_minima=rmin.tolist(), median_cpu_of_minima=float(np.median(rmin)))
        print(label, "default / timing='off', CPU of each mode's fastest repetition",
              np.round(rmin, 2).tolist(), f"(median {np.median(rmin):.2f})")
    return out


def _differences(new, old):
    """How far this revision's results lie from the baseline's, per run and mode."""
    out = {}
    for run in new:
        for mode in MODES:
            a, b = new[run][mode], old[run][mode]
            dp = (np.array(a["positions"]) - np.array(b["positions"]))[1:]
            d = {"positions_rms_um": float(np.sqrt(np.mean(dp ** 2)) * 1e6),
                 "positions_max_um": float(np.abs(dp).max() * 1e6),
                 "sigma_max_rel": float(np.abs(np.array(a["position_std"])[1:]
                                               / np.array(b["position_std"])[1:] - 1).max())}
            if "lag_ms" in a and "lag_ms" in b:
                d["lag_over_sigma"] = (a["lag_ms"] - b["lag_ms"]) / b["lag_std_ms"]
                d["beat_over_sigma_max"] = float(np.abs((np.array(a["beat"]) - b["beat"])
                                                        / np.array(b["beat_std"])).max())
                dph = (np.array(a["phase"]) - b["phase"] + 0.5) % 1 - 0.5
                d["phase_over_sigma_max"] = float(np.abs(dph / np.array(b["phase_std"])).max())
            out[f"{run} {mode}"] = d
            print(f"run {run} {mode}: this revision - baseline", json.dumps(
                {k: float(f"{v:.3g}") for k, v in d.items()}))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, nargs="*", default=[1, 2, 3, 4, 5])
    ap.add_argument("--trim", type=float, default=None)
    ap.add_argument("--json", default=None)
    ap.add_argument("--baseline", default=None,
                    help="git revision to time and compare side by side (fresh processes)")
    ap.add_argument("--prime", action="store_true",
                    help="calibrate each run once in both modes, untimed, before the timing")
    ap.add_argument("--repeat", type=int, default=1,
                    help="time the two modes in turn this many times (medians)")
    ap.add_argument("--pass-tol", type=float, default=None,
                    help="the intermediate passes' tolerance (calibrate's PASS_TOL) for this "
                         "revision's calibrations, a study of that setting")
    ap.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.pass_tol is not None:
        import importlib

        importlib.import_module("imuarray.calibration.calibrate").PASS_TOL = a.pass_tol
    if a.worker is not None:  # one run in this process, for --baseline
        Path(a.json).write_text(json.dumps(measure(a.worker, a.trim, warm_up=True,
                                                     prime=a.prime, repeat=a.repeat)))
        return
    out = {"machine": f"{platform.node()} {os.cpu_count()} cores, {platform.python_version()}",
           "load_start": os.getloadavg()[0], "trim": a.trim, "prime": a.prime,
           "pass_tol": a.pass_tol,
           "repeat": a.repeat, "runs": {}}
    if a.baseline is None:
        for run in a.runs:
            out["runs"][run] = measure(run, a.trim, prime=a.prime, repeat=a.repeat)
            _print_run(run, out["runs"][run])
        out.update(_summary(list(out["runs"].values()), "this revision"))
    else:
        rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", a.baseline],
                             capture_output=True, text=True, check=True).stdout.strip()
        out["baseline"] = {"revision": rev, "runs": {}}
        with tempfile.TemporaryDirectory() as tmp:
            path = _export(rev, tmp)
            for i, run in enumerate(a.runs):
                for which in (("new", "old") if i % 2 == 0 else ("old", "new")):
                    row = _in_process(run, a.trim, None if which == "new" else path,
                                      prime=a.prime, repeat=a.repeat)
                    (out["runs"] if which == "new" else out["baseline"]["runs"])[run] = row
                    _print_run(run, row, "this revision" if which == "new" else rev)
        out.update(_summary([out["runs"][r] for r in a.runs], "this revision"))
        out["baseline"].update(_summary([out["baseline"]["runs"][r] for r in a.runs], rev))
        out["differences"] = _differences(out["runs"], out["baseline"]["runs"])
    out["load_end"] = os.getloadavg()[0]
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))


def _print_run(run, row, label="this revision"):
    for mode in MODES:
        print(label, run, mode, json.dumps({k: (round(v, 4) if isinstance(v, float) else v)
                                            for k, v in row[mode].items()
                                            if k not in ("beat_std", "phase", "phase_std",
                                                         "positions", "position_std", "beat")}),
              flush=True)


if __name__ == "__main__":
    main()
