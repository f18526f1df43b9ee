"""Throughput of imuarray.datasets.

- ``simulate``: 32 IMUs × 100,000 samples (default options: 20 static poses,
  noise, saturation); target ≤ 2 s.
- ``write_mcap`` / ``read_mcap`` of that log; targets ≤ 2 s each; file size.
- ``write_mcap`` side by side with the same frames written through the
  ``mcap`` package's ``Writer`` (one ``add_message`` per frame, zstd at its
  default level): the ratio is why the frames' records are laid out by numpy.
- ``iter_mcap`` over the same file (lazy, per sample).
- ``load_mimu4444`` and ``segment_static`` on the real runs, if present
  (``../shared/data/mimu4444`` from the repository root, or
  ``$IMUARRAY_MIMU4444``), with their frame counts and poses found.
- ROS 2 export/import (one ``sensor_msgs/msg/Imu`` per IMU per sample),
  8 IMUs × 2,000 samples, as time per message.

Every figure is the median of ``--repeat`` runs (default 5).

Usage::

    python benchmarks/bench_datasets.py [--repeat N] [--quick]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from imuarray.datasets import (iter_mcap, load_mimu4444, mimu4444, read_mcap, read_ros2_mcap,
                               segment_static, simulate, write_mcap, write_ros2_mcap)
from imuarray.datasets.ros2_io import default_topics


CPU = {}  # label -> median CPU time of the last median_time call


def median_time(fn, repeat):
    """Median wall time (s) of ``repeat`` calls and the last result; the
    median CPU time of the process goes to ``CPU["last"]`` (on a shared
    machine the wall time includes waiting for the other jobs)."""
    times, cpu, out = [], [], None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    CPU["last"] = statistics.median(cpu)
    return statistics.median(times), out


def _write_with_mcap_writer(log, path):
    """The frames of ``write_mcap`` through ``mcap.writer.Writer``."""
    import json

    from mcap.writer import Writer

    from imuarray.datasets._mcap_frames import SCHEMA_NAME, FrameLayout, frame_descriptor_set
    from imuarray.datasets.mcap_io import TOPIC

    layout = FrameLayout(log.n_accel, log.n_gyro, log.pose is not None)
    t = np.round(log.time * 1e9).astype(np.int64)
    frames = layout.encode(t, log.accel, log.gyro, log.accel_valid, log.gyro_valid, log.pose)
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("imuarray", {"board": json.dumps(log.board.to_dict())})
        cid = w.register_channel(TOPIC, "protobuf",
                                 w.register_schema(SCHEMA_NAME, "protobuf",
                                                   frame_descriptor_set()))
        for i in range(frames.shape[0]):
            w.add_message(cid, int(t[i]), frames[i].tobytes(), int(t[i]), i)
        w.finish()


def data_dir():
    env = os.environ.get("IMUARRAY_MIMU4444")
    root = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "mimu4444"
    path = Path(env) if env else root
    return path if (path / "exp_1" / "data.bin").exists() else None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="10,000 samples instead of 100,000")
    args = ap.parse_args(argv)
    n = 10_000 if args.quick else 100_000
    rate = 100.0
    print(f"# {platform.node()} · {platform.processor() or platform.machine()} · "
          f"{os.cpu_count()} CPUs · Python {platform.python_version()} · numpy {np.__version__}")
    print(f"# median of {args.repeat} runs; load average {os.getloadavg()[0]:.2f}")
    board = mimu4444()
    t, log = median_time(lambda: simulate(board, duration=n / rate, rate=rate, seed=1),
                         args.repeat)
    print(f"simulate 32 IMUs x {n} samples          {t:7.3f} s   (CPU {CPU['last']:.3f} s)")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "log.mcap"
        t, _ = median_time(lambda: write_mcap(log, path), args.repeat)  # level 1
        size = path.stat().st_size
        raw = log.n_samples * (log.n_accel + log.n_gyro) * 3 * 8
        print(f"write_mcap                              {t:7.3f} s   (CPU {CPU['last']:.3f} s)   "
              f"{size / 1e6:.1f} MB ({size / raw:.2f} of the raw doubles)")
        smaller = Path(tmp) / "level3.mcap"
        t3, _ = median_time(lambda: write_mcap(log, smaller, level=3), args.repeat)
        print(f"write_mcap level=3                      {t3:7.3f} s   (CPU {CPU['last']:.3f} s)   "
              f"{smaller.stat().st_size / 1e6:.1f} MB")
        ours, theirs = [], []
        for _ in range(args.repeat):  # alternately, so both see the same load
            median_time(lambda: write_mcap(log, path), 1)
            ours.append(CPU["last"])
            median_time(lambda: _write_with_mcap_writer(log, smaller), 1)
            theirs.append(CPU["last"])
        a, b = statistics.median(ours), statistics.median(theirs)
        print(f"write_mcap vs mcap.writer.Writer (CPU)  {a:7.3f} s vs {b:.3f} s: "
              f"Writer / write_mcap = {b / a:.2f}")
        t, back = median_time(lambda: read_mcap(path), args.repeat)
        assert np.array_equal(back.accel, log.accel)
        print(f"read_mcap                               {t:7.3f} s   (CPU {CPU['last']:.3f} s)")
        t, count = median_time(lambda: sum(1 for _ in iter_mcap(path)), max(1, args.repeat // 2))
        print(f"iter_mcap (all {count} samples)          {t:7.3f} s   "
              f"{t / count * 1e6:.1f} µs/sample")

        tracemalloc.start()
        for _ in iter_mcap(path):
            pass
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        print(f"iter_mcap peak Python memory            {peak / 1e6:7.1f} MB "
              f"(file {size / 1e6:.0f} MB: bounded by a chunk and a batch)")

        small = simulate(mimu4444(corners=True), duration=20.0, rate=rate, seed=2, n_poses=0)
        rpath = Path(tmp) / "ros2.mcap"
        n_msg = small.n_samples * small.n_accel
        t, _ = median_time(lambda: write_ros2_mcap(small, rpath), max(1, args.repeat // 2))
        print(f"write_ros2_mcap 8 IMUs x {small.n_samples} samples     {t:7.3f} s   "
              f"{t / n_msg * 1e6:.1f} µs/message")
        t, _ = median_time(lambda: read_ros2_mcap(rpath, default_topics(8)),
                           max(1, args.repeat // 2))
        print(f"read_ros2_mcap                          {t:7.3f} s   "
              f"{t / n_msg * 1e6:.1f} µs/message")

    root = data_dir()
    if root is None:
        print("real MIMU4444 runs: absent, skipped")
        return 0
    for run in sorted(root.glob("exp_*/data.bin")):
        t_load, real = median_time(lambda: load_mimu4444(run), args.repeat)
        t_seg, seg = median_time(lambda: segment_static(real), args.repeat)
        m = real.metadata
        a = np.where(real.accel_valid[..., None], real.accel, np.nan)
        means = np.array([np.nanmean(a[s:e], axis=0) for s, e in seg.static])
        arr = np.linalg.norm(means.mean(axis=1), axis=-1) / 9.81 - 1
        imu = np.linalg.norm(means, axis=-1) / 9.81 - 1
        print(f"{run.parent.name}: load {t_load * 1e3:6.1f} ms, segment {t_seg * 1e3:5.1f} ms; "
              f"{m['n_frames']} frames, {m['n_bad_frames']} bad, {m['n_lost_frames']} lost; "
              f"{seg.n_poses} poses; static |mean accel| "
              f"{100 * arr.min():+.2f}..{100 * arr.max():+.2f} %, "
              f"per IMU {100 * imu.min():+.2f}..{100 * imu.max():+.2f} %; "
              f"gyro saturated {100 * (~real.gyro_valid).mean():.2f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
