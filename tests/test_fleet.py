"""Scale out: monte_carlo and calibrate_many on a serial executor,
the local process pool and a Dask LocalCluster; the fleet summary, reruns
and interruptions; the fleet and montecarlo CLI."""

import csv
import doctest
import os
import sys
from concurrent.futures import BrokenExecutor, Future

import numpy as np
import pytest

from imuarray.calibration import Calibration
from imuarray.calibration import executors, fleet, montecarlo
from imuarray.cli import main
from imuarray.calibration.fleet import (SUMMARY_COLUMNS, AccuracyTrial, SerialExecutor,
                                        board_names, calibrate_many, monte_carlo)
from imuarray.datasets import mimu4444, simulate, write_mcap

PERFECT = dict(accel_gain_std=0.0, accel_bias_std=0.0, gyro_gain_std=0.0, gyro_bias_std=0.0)
SEEDS = [5, 3, 9, 3]  # out of order, one repeated


def _blas_threads(seed):
    from threadpoolctl import threadpool_info

    return seed, max(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")


def _fails_on_two(seed):
    if seed == 2:
        raise ValueError("bad seed")
    return seed


def _positions(results):
    return [r.positions for r in results]


@pytest.fixture(scope="module")
def trial():
    return AccuracyTrial(mimu4444(corners=True), motion=1.0)


@pytest.fixture(scope="module")
def serial_results(trial):
    return monte_carlo(trial, SEEDS, executor=SerialExecutor())


# ------------------------------------------------------------- monte carlo
def test_monte_carlo_same_results_in_seed_order_serial_and_process_pool(trial, serial_results):
    assert [r.seed for r in serial_results] == SEEDS
    assert all(r.converged for r in serial_results)
    # the repeated seed gives the same numbers, another seed other numbers
    assert np.array_equal(serial_results[1].positions, serial_results[3].positions)
    assert not np.array_equal(serial_results[0].positions, serial_results[1].positions)
    pooled = monte_carlo(trial, SEEDS)  # default: local process pool, one worker per core
    assert [r.seed for r in pooled] == SEEDS
    for a, b in zip(_positions(serial_results), _positions(pooled)):
        assert np.array_equal(a, b)  # bit-identical, not merely close


@pytest.fixture(scope="module")
def dask_cluster():
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        yield cluster


def test_monte_carlo_same_results_on_a_dask_local_cluster(trial, serial_results, dask_cluster):
    from dask.distributed import Client

    with Client(dask_cluster) as client:
        results = monte_carlo(trial, SEEDS, executor=client.get_executor())
        assert len(client.scheduler_info()["workers"]) == 2
    assert [r.seed for r in results] == SEEDS
    for a, b in zip(_positions(serial_results), _positions(results)):
        assert np.array_equal(a, b)


def test_cli_montecarlo_on_a_scheduler_matches_the_serial_run(dask_cluster, tmp_path, capsys):
    tables = []
    for how in (["--workers", "1"], ["--scheduler", dask_cluster.scheduler_address]):
        out = tmp_path / f"{how[0][2:]}.csv"
        assert main(["montecarlo", "--trials", "3", "--motion", "1", "-o", str(out),
                     "--no-progress"] + how) == 0
        with open(out, newline="") as f:
            tables.append([{k: v for k, v in r.items() if k != "seconds"}
                           for r in csv.DictReader(f)])
    assert tables[0] == tables[1] and len(tables[0]) == 3
    assert "ratio " in capsys.readouterr().out


def test_accuracy_trial_is_near_the_bound(serial_results):
    err = np.array([r.error[1:] for r in serial_results])
    crb = np.array([r.crb_std[1:] for r in serial_results])
    ratio = np.sqrt(np.mean(err ** 2) / np.mean(crb ** 2))
    assert 0.3 < ratio < 2.5  # 4 trials × 21 coordinates: loose, but catches a wrong gauge
    assert all(np.all(r.error[0] == 0) for r in serial_results)


def test_every_task_has_one_blas_thread_and_the_caller_keeps_its_own():
    before = _blas_threads(0)[1]
    assert monte_carlo(_blas_threads, [1, 2], executor=SerialExecutor()) == [(1, 1), (2, 1)]
    assert monte_carlo(_blas_threads, [1, 2, 3]) == [(1, 1), (2, 1), (3, 1)]
    assert _blas_threads(0)[1] == before


def test_monte_carlo_failures_name_the_seed():
    with pytest.raises(ValueError, match="bad seed") as info:
        monte_carlo(_fails_on_two, [0, 1, 2, 3], executor=SerialExecutor())
    if sys.version_info >= (3, 11):
        assert any("seed 2 (index 2)" in note for note in info.value.__notes__)
    with pytest.raises(TypeError, match="executor must be a concurrent.futures.Executor"):
        monte_carlo(_fails_on_two, [0], executor="dask")
    with pytest.raises(TypeError, match="trial must be callable"):
        monte_carlo(3, [0])
    assert monte_carlo(_fails_on_two, []) == []


# -------------------------------------------------------------------- fleet
@pytest.fixture(scope="module")
def boards(tmp_path_factory):
    """Two good recordings (one built 1.5 mm off its layout) and two bad."""
    d = tmp_path_factory.mktemp("fleet")
    board = mimu4444(corners=True)
    good = simulate(board, duration=3.0, rate=100.0, seed=1, n_poses=0, position_std=2e-5,
                    **PERFECT)
    off = simulate(board, duration=3.0, rate=100.0, seed=2, n_poses=0, position_std=1e-3,
                   **PERFECT)
    (d / "a").mkdir()
    (d / "b").mkdir()
    write_mcap(good, d / "a" / "board.mcap")
    write_mcap(off, d / "b" / "board.mcap")
    (d / "noise.bin").write_bytes(np.random.default_rng(0).bytes(4000))
    return [d / "a" / "board.mcap", d / "b" / "board.mcap", d / "noise.bin",
            d / "missing.mcap"]


def _read_summary(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == SUMMARY_COLUMNS
    return [dict(zip(rows[0], r)) for r in rows[1:]]


def test_calibrate_many_writes_results_and_summary_and_never_loses_a_board(boards, tmp_path):
    rows = calibrate_many(boards, output_dir=tmp_path, threshold=0.5e-3, summary="fleet.csv",
                          model="positions")
    assert [r.board for r in rows] == ["a_board", "b_board", "noise", "missing"]
    assert [r.status for r in rows] == ["ok", "ok", "failed", "failed"]
    assert [r.passed for r in rows] == [True, False, False, False]
    assert rows[0].max_deviation < 0.2e-3 < 0.5e-3 < rows[1].max_deviation
    assert "mm from its nominal position (threshold 0.5 mm)" in rows[1].reason
    assert rows[2].reason.startswith("FormatError: ") and "neither a MIMU4444" in rows[2].reason
    assert rows[3].reason.startswith("FileNotFoundError: ")
    table = _read_summary(tmp_path / "fleet.csv")
    assert [t["board"] for t in table] == [r.board for r in rows]
    assert [t["pass"] for t in table] == ["pass", "fail", "fail", "fail"]
    assert float(table[1]["max_deviation_m"]) == rows[1].max_deviation
    assert table[2]["reason"] == rows[2].reason and table[2]["result"] == ""
    for r in rows[:2]:
        cal = Calibration.load(r.result)
        assert cal.model == "positions" and cal.metadata["log"] == r.log
        assert float(np.sqrt(np.mean(cal.residual_rms_accel ** 2))) == r.residual_rms_accel
    assert sorted(os.listdir(tmp_path)) == ["a_board.yaml", "b_board.yaml", "fleet.csv"]

    # a rerun reuses the results that load and retries the failures
    os.remove(tmp_path / "b_board.yaml")
    again = calibrate_many(boards, output_dir=tmp_path, threshold=0.5e-3, summary="fleet.csv",
                           model="positions", executor=SerialExecutor())
    assert [r.reused for r in again] == [True, False, False, False]
    assert again[1].max_deviation == rows[1].max_deviation  # same file, same numbers
    assert [r.status for r in again] == [r.status for r in rows]
    # a result in another gauge is not one to reuse
    other = calibrate_many(boards[:2], output_dir=tmp_path, summary="fleet.csv",
                           model="positions", reference=1, executor=SerialExecutor())
    assert not other[0].reused and Calibration.load(other[0].result).reference == 1
    assert other[0].passed is None  # no threshold: not judged
    # nor one made without the trim asked for now, and a trimmed one is
    # reused by a trimmed rerun
    trimmed = calibrate_many(boards[:1], output_dir=tmp_path, summary="fleet.csv",
                             model="positions", reference=1, trim=3.0,
                             executor=SerialExecutor())
    assert not trimmed[0].reused and Calibration.load(trimmed[0].result).metadata["trim"] == 3.0
    again = calibrate_many(boards[:1], output_dir=tmp_path, summary="fleet.csv",
                           model="positions", reference=1, trim=3.0, executor=SerialExecutor())
    assert again[0].reused


class _Flaky(SerialExecutor):
    """Runs tasks in this thread; the ``crash``-th task's worker 'dies', the
    ``interrupt``-th submission is Ctrl-C."""

    def __init__(self, crash=None, interrupt=None):
        self.n, self.crash, self.interrupt = 0, crash, interrupt

    def submit(self, fn, /, *args, **kwargs):
        self.n += 1
        if self.n == self.interrupt:
            raise KeyboardInterrupt
        if self.n == self.crash:
            f = Future()
            f.set_exception(BrokenExecutor("a worker process died"))
            return f
        return super().submit(fn, *args, **kwargs)


def test_an_interrupted_run_leaves_complete_files_and_a_consistent_summary(boards, tmp_path):
    with pytest.raises(KeyboardInterrupt):
        calibrate_many(boards[:2], output_dir=tmp_path, model="positions",
                       executor=_Flaky(interrupt=2))
    table = _read_summary(tmp_path / "summary.csv")
    assert [t["status"] for t in table] == ["ok", "pending"]
    assert Calibration.load(tmp_path / "a_board.yaml").converged
    assert sorted(os.listdir(tmp_path)) == ["a_board.yaml", "summary.csv"]  # no temporaries
    # the rerun finishes; a worker that dies fails its board only
    rows = calibrate_many(boards[:2], output_dir=tmp_path,
                          model="positions", executor=_Flaky(crash=1))
    assert [r.status for r in rows] == ["ok", "failed"]
    assert rows[0].reused and rows[1].reason == "BrokenExecutor: a worker process died"
    assert [t["status"] for t in _read_summary(tmp_path / "summary.csv")] == ["ok", "failed"]


def test_a_result_file_of_another_recording_is_not_overwritten(boards, tmp_path):
    calibrate_many(boards[:2], output_dir=tmp_path, model="positions",
                   executor=SerialExecutor())
    os.replace(tmp_path / "a_board.yaml", tmp_path / "b_board.yaml")
    rows = calibrate_many(boards[:2], output_dir=tmp_path, model="positions",
                          executor=SerialExecutor())
    assert [r.status for r in rows] == ["ok", "failed"]
    assert "holds the result of" in rows[1].reason and str(boards[0]) in rows[1].reason
    assert Calibration.load(tmp_path / "b_board.yaml").metadata["log"] == str(boards[0])


def test_calibrate_many_passes_every_option_to_calibrate(boards, tmp_path):
    from imuarray.calibration import calibrate
    from imuarray.datasets import open_recording

    log_ = open_recording(boards[0])
    options = dict(model="positions", method="gauss-newton", reference=1,
                   initial=log_.board.positions + 1e-4, accel_std=0.03, gyro_std=0.004,
                   max_iter=2, tol=1e-9, gravity=9.81, covariance="sandwich",
                   segment_seconds=0.05, excitation_threshold=2e-3, workers=2, trim=3.0)
    rows = calibrate_many(boards[:1], output_dir=tmp_path, executor=SerialExecutor(), **options)
    direct = calibrate(log_, **options)
    assert rows[0].status == ("ok" if direct.converged else "not converged")
    assert direct.iterations == 4 and not direct.converged  # max_iter in each of two passes
    assert direct.reference == 1 and direct.excitation.threshold == 2e-3
    assert "of 0.05 s" in direct.sigma and direct.metadata["trim"] == 3.0
    assert Calibration.load(rows[0].result) == Calibration(**{
        **{f: getattr(direct, f) for f in direct.__dataclass_fields__},
        "metadata": {**direct.metadata, "log": str(boards[0])}})


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(output_dir="/nonexistent-dir"), FileNotFoundError, "does not exist; create it"),
    (dict(paths=["x.mcap", "./x.mcap"]), ValueError, "is given twice"),
    (dict(max_iters=3), TypeError, "unexpected keyword argument 'max_iters'"),
    (dict(threshold=-1.0), ValueError, "threshold must be a positive distance in metres"),
])
def test_calibrate_many_refuses_bad_arguments(tmp_path, kwargs, error, match):
    kwargs = {"paths": ["x.mcap"], "output_dir": tmp_path, **kwargs}
    with pytest.raises(error, match=match):
        calibrate_many(kwargs.pop("paths"), **kwargs)
    assert os.listdir(tmp_path) == []


def test_board_names_are_unique_and_file_name_safe():
    assert board_names(["r/exp 1/data.bin", "r/exp 2/data.bin", "q/SN7.mcap"]) == \
        ["exp_1_data", "exp_2_data", "SN7"]
    names = board_names(["x/a/b.mcap", "y/a/b.mcap", "a_b.mcap"])
    assert names[:2] == ["x_a_b", "y_a_b"] and len(set(names)) == 3


@pytest.mark.parametrize("module, examples", [(fleet, 8), (montecarlo, 9), (executors, 1)])
def test_doctests(module, examples):
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.failed == 0 and result.attempted >= examples


# ---------------------------------------------------------------------- CLI
def test_cli_fleet_run(boards, tmp_path, capsys):
    summary = tmp_path / "fleet.csv"
    argv = ["calibrate", str(boards[0]), str(boards[1]), "--summary", str(summary),
            "--threshold", "0.5", "--model", "positions", "--workers", "2", "--no-progress"]
    assert main(argv) == 1  # one board is off its layout
    out = capsys.readouterr().out
    assert "2 boards: 2 calibrated, 0 failed, 1 passed 0.5 mm; wrote " in out
    assert [t["pass"] for t in _read_summary(summary)] == ["pass", "fail"]
    assert main(argv[:5] + ["--model", "positions", "--no-progress"]) == 0  # no threshold
    assert "ok (earlier)" in capsys.readouterr().out


def test_cli_montecarlo(tmp_path, capsys):
    out = tmp_path / "trials.csv"
    assert main(["montecarlo", "--trials", "3", "--seed", "4", "--motion", "1", "--workers", "1",
                 "-o", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "3 trials (seeds 4..6)" in text and "converged 3/3" in text
    ratio = float(text.split("ratio ")[1].split()[0])
    assert 0.2 < ratio < 3.0
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["seed"] for r in rows] == ["4", "5", "6"]
    assert all(r["converged"] == "true" and float(r["error_rms_um"]) > 0 for r in rows)
    assert main(["montecarlo", "--trials", "1", "-o", str(out), "--no-progress"]) == 2
    assert "exists; pass --force" in capsys.readouterr().err


def test_with_board_keeps_per_axis_masks_and_reading_instants():
    """Changing a log's nominal layout (the CLI's --board) loses none of what
    the log carries beyond its triads."""
    from imuarray.calibration.fleet import with_board
    from imuarray.datasets import ArrayLog, mimu4444

    rng = np.random.default_rng(7)
    board = mimu4444(corners=True)
    n, K = 20, board.n_accel
    t = np.arange(n) / 62.5
    axv = rng.random((n, K, 3)) > 0.1
    gxv = rng.random((n, K, 3)) > 0.1
    rt = t[:, None] + rng.uniform(0, 1e-3, (n, K))
    log_ = ArrayLog(t, rng.normal(size=(n, K, 3)), rng.normal(size=(n, K, 3)), board=board,
                    accel_axis_valid=axv, gyro_axis_valid=gxv, reading_time=rt)
    got = with_board(log_, mimu4444(corners=True), "--board mimu4444-corners")
    np.testing.assert_array_equal(got.accel_axis_valid, log_.accel_axis_valid)
    np.testing.assert_array_equal(got.gyro_axis_valid, log_.gyro_axis_valid)
    np.testing.assert_array_equal(got.reading_time, log_.reading_time)
    np.testing.assert_array_equal(got.accel_valid, log_.accel_valid)
