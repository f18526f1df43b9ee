"""Smoke tests of imuarray.plots: every figure function draws,
labels both axes with a unit, and has a legend; matplotlib stays out of
``import imuarray.calibration``."""

import re
import subprocess
import sys

import numpy as np
import pytest

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from imuarray import plots  # noqa: E402

UNIT = re.compile(r"\[[^\]]+\]")


def check(ax):
    assert UNIT.search(ax.get_xlabel()), f"x label without a [unit]: {ax.get_xlabel()!r}"
    assert UNIT.search(ax.get_ylabel()), f"y label without a [unit]: {ax.get_ylabel()!r}"
    leg = ax.get_legend()
    assert leg is not None, "no legend"
    assert len(leg.get_texts()) >= 1
    assert all(t.get_text() for t in leg.get_texts())
    plt.close(ax.figure)


RNG = np.random.default_rng(0)
R = 3
K = 4

CASES = {
    "rmse_vs_rate": lambda: plots.rmse_vs_rate(
        np.deg2rad([10, 100, 1000]), {"perfect": [0.2, 0.19, 0.1], "CRB": [0.2, 0.19, 0.1]},
        bands={"perfect": ([0.1] * 3, [0.3] * 3)}),
    "residual_vs_rate": lambda: plots.residual_vs_rate(
        np.deg2rad([10, 100, 1000, 3000]), {"nominal": [1.0, 2.0, np.nan]}),
    "position_iterates": lambda: plots.position_iterates(
        RNG.normal(size=(5, K, 3)) * 1e-2, RNG.normal(size=(K, 3)) * 1e-2),
    "error_vs_iterations": lambda: plots.error_vs_iterations(
        np.arange(4), {"1 s": [1e-3, 1e-4, 5e-5, 5e-5]}, floors={"1 s": 4e-5}),
    "convergence_basin": lambda: plots.convergence_basin(
        [1e-3, 1e-2, 1e-1], {"Gauss–Newton": [1, 1, 0.5]}),
    "cost_history": lambda: plots.cost_history({"a": [10.0, 5.0, 4.0], "b": [10.0, 4.0]}),
    "position_error_over_time": lambda: plots.position_error_over_time(
        np.arange(10.0), RNG.normal(size=10) * 1e-5, np.full(10, 1e-5),
        batch=([1.0, 5.0], [1e-6, -2e-6], [3e-6, 1e-6]), crb=(np.arange(1.0, 10.0), np.full(9, 1e-5))),
    "rms_over_time": lambda: plots.rms_over_time(
        {"EKF": (np.arange(1.0, 5.0), np.ones(4) * 1e-5), "EKF σ": (np.arange(1.0, 5.0), np.ones(4) * 2e-5),
         "batch": ([2.0], [1e-5]), "CRB": ([1.0, 4.0], [2e-5, 1e-5])}),
    "nees": lambda: plots.nees(np.arange(10.0), np.full(10, 3.0), dof=3, n_runs=20),
    "positions_vs_nominal": lambda: plots.positions_vs_nominal(
        RNG.normal(size=(R, K, 3)) * 1e-4, np.tile(np.eye(3) * 1e-10, (R, K, 1, 1)),
        np.zeros((K, 3))),
    "scatter_vs_sigma": lambda: plots.scatter_vs_sigma(
        np.array([1e-5, 2e-5]), {"sandwich": np.array([1.5e-5, 2e-5])}),
    "residual_histograms": lambda: plots.residual_histograms(
        {"before": RNG.normal(size=1000), "after": 0.5 * RNG.normal(size=1000)}),
    "cross_validation": lambda: plots.cross_validation(
        np.ones((2, 3)), row_labels=["run 1", "run 2"], col_labels=["1", "2", "3"],
        baseline=np.full(3, 2.0)),
    "time_vs_size": lambda: plots.time_vs_size([100, 1000], {"ours": [0.1, 0.5], "scipy": [1.0, np.nan]}),
    "timing_bars": lambda: plots.timing_bars({"ours": 0.1, "scipy": 1.0}),
    "accuracy_bars": lambda: plots.accuracy_bars({"ours": 1.0, "scipy": 1.1},
                                                 ylabel="RMS error [µm]", reference=0.9),
    "residual_over_time": lambda: plots.residual_over_time(
        np.arange(10.0), {"timing off": RNG.normal(size=10), "timing on": RNG.normal(size=10)}),
    "readout_delays": lambda: plots.readout_delays(
        np.arange(10.0), RNG.uniform(0, 1e-3, 10), sawtooth=np.mod(np.arange(10.0) * 3e-4, 1e-3),
        weight=np.ones(10), period=1e-3),
    "beat_frequencies": lambda: plots.beat_frequencies(
        RNG.normal(size=(R, K)), np.full((R, K), 1e-3), relative=True),
    "position_ellipses": lambda: plots.position_ellipses(
        {"timing off": (RNG.normal(size=(R, K, 3)) * 1e-5, np.tile(np.eye(3) * 1e-10, (R, K, 1, 1))),
         "timing on": (RNG.normal(size=(R, K, 3)) * 1e-5, np.tile(np.eye(3) * 1e-11, (R, K, 1, 1)))},
        imu=1, centre=np.zeros(3)),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_figure_has_units_and_legend(name):
    check(CASES[name]())


def test_every_public_function_is_covered():
    public = {n for n in plots.__all__ if n != "new_axes"}
    assert public == set(CASES)


def test_units_in_display_scale():
    ax = plots.position_iterates(np.zeros((2, 2, 3)) + [[[0, 0, 0], [0.01, 0.02, 0]]],
                                 np.array([[0, 0, 0], [0.01, 0.02, 0.0]]))
    x, y = ax.lines[0].get_data()
    assert ax.get_xlabel() == "x [mm]" and np.allclose(x, 10.0) and np.allclose(y, 20.0)
    plt.close(ax.figure)


def test_draws_on_given_axes():
    axs = plots.new_axes(2)
    out = plots.convergence_basin([1e-3], {"a": [1.0]}, ax=axs[1])
    assert out is axs[1] and not axs[0].lines
    plt.close(axs[0].figure)


def test_calibration_import_does_not_import_matplotlib():
    code = ("import sys, imuarray.calibration, imuarray.plots; "
            "assert 'matplotlib' not in sys.modules, 'matplotlib imported'")
    subprocess.run([sys.executable, "-c", code], check=True)
