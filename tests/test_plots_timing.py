"""What the read-out timing figures of imuarray.plots draw: values in the
display unit of their axes, the readings they leave out, the ellipses'
size from the covariance."""

import numpy as np
import pytest

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from imuarray import plots  # noqa: E402


def test_residual_histograms_scale_and_unit_in_legend():
    rng = np.random.default_rng(3)
    e = rng.normal(scale=np.deg2rad(2.0), size=20000)  # rad/s
    ax = plots.residual_histograms({"gyro": e}, quantity="gyroscope residual", unit="°/s",
                                   scale=180 / np.pi)
    assert ax.get_xlabel() == "gyroscope residual [°/s]"
    rms = np.sqrt(np.mean(np.rad2deg(e) ** 2))
    assert ax.get_legend().get_texts()[0].get_text() == f"gyro (RMS {rms:.3g} °/s)"
    assert 1.9 < rms < 2.1
    plt.close(ax.figure)


def test_residual_histograms_default_stays_in_m_per_s2():
    ax = plots.residual_histograms({"a": np.array([1.0, -1.0])})
    assert ax.get_xlabel() == "accelerometer residual [m/s²]"
    assert ax.get_legend().get_texts()[0].get_text() == "a (RMS 1 m/s²)"
    plt.close(ax.figure)


def test_residual_over_time_draws_in_display_unit():
    t = np.arange(4.0)
    y = np.deg2rad([1.0, -2.0, np.nan, 3.0])
    ax = plots.residual_over_time(t, {"off": y}, quantity="gyroscope residual", unit="°/s",
                                  scale=180 / np.pi)
    _, yd = ax.lines[0].get_data()
    np.testing.assert_allclose(yd, [1.0, -2.0, np.nan, 3.0])
    assert "RMS 2.16 °/s" in ax.get_legend().get_texts()[0].get_text()
    plt.close(ax.figure)


def test_readout_delays_in_ms_leaves_out_unweighted_and_breaks_at_wraps():
    t = np.arange(6.0)
    tau = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6]) * 1e-3
    w = np.array([1, 0, 1, 1, 0, 1.0])
    saw = np.array([0.2, 0.6, 1.0e-3 * 1e3 - 0.05, 0.05, 0.45, 0.85]) * 1e-3
    ax = plots.readout_delays(t, tau, sawtooth=saw, weight=w, period=1e-3)
    x, y = ax.lines[0].get_data()
    np.testing.assert_allclose(x, [0, 2, 3, 5])
    np.testing.assert_allclose(y, [0.1, 0.3, 0.4, 0.6])
    xs, ys = ax.lines[1].get_data()
    assert np.isnan(ys).sum() == 1 and np.isnan(ys[3])  # one wrap, between 0.95 and 0.05 ms
    assert ax.get_ylim() == pytest.approx((-0.25, 1.25))
    assert ax.get_ylabel() == "read-out age τ [ms]"
    plt.close(ax.figure)


def test_beat_frequencies_relative_removes_each_chips_mean_in_mHz():
    beat = np.array([[1.0, -2.0], [1.002, -2.004]])
    sd = np.array([[1e-4, 2e-4], [3e-4, 4e-4]])
    ax = plots.beat_frequencies(beat, sd, relative=True, labels=["a", "b"])
    ys = [c.lines[0].get_ydata() for c in ax.containers]
    np.testing.assert_allclose(ys[0], [-1.0, 2.0], atol=1e-9)
    np.testing.assert_allclose(ys[1], [1.0, -2.0], atol=1e-9)
    assert "mHz" in ax.get_ylabel()
    plt.close(ax.figure)
    ax = plots.beat_frequencies(beat, sd)
    np.testing.assert_allclose(ax.containers[1].lines[0].get_ydata(), beat[1])
    assert ax.get_ylabel() == "beat frequency ν [Hz]"
    plt.close(ax.figure)


def test_position_ellipses_radius_is_n_sigma_times_std():
    R, K = 2, 3
    P = np.zeros((R, K, 3))
    P[:, 1] = [[1e-5, 2e-5, 0.0], [3e-5, 4e-5, 0.0]]
    C = np.zeros((R, K, 3, 3))
    C[:, 1] = np.diag([(4e-6) ** 2, (1e-6) ** 2, 1.0])
    ax = plots.position_ellipses({"m": (P, C)}, imu=1, centre=[1e-5, 2e-5, 0.0],
                                 n_sigma=(1.0, 2.0))
    marker = ax.lines[0].get_data()
    np.testing.assert_allclose(np.ravel(marker), [0.0, 0.0], atol=1e-9)
    for line, ns in zip(ax.lines[1:3], (1.0, 2.0)):
        x, y = line.get_data()
        assert np.ptp(x) == pytest.approx(2 * ns * 4.0, rel=1e-3)  # µm
        assert np.ptp(y) == pytest.approx(2 * ns * 1.0, rel=1e-3)
    x, y = ax.lines[4].get_data()  # second run, 1σ: centred on (20, 20) µm
    assert np.mean([x.min(), x.max()]) == pytest.approx(20.0, abs=0.01)
    assert np.mean([y.min(), y.max()]) == pytest.approx(20.0, abs=0.01)
    plt.close(ax.figure)
