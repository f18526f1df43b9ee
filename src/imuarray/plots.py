"""Figures of the notebooks (``notebooks/*.ipynb``): one function per kind of
figure, each drawing on a matplotlib ``Axes`` and returning it.

Needs the ``plots`` extra (matplotlib). matplotlib is imported inside the
functions, never at the import of :mod:`imuarray.calibration`, so the library
runs without it. Every function labels both axes with their units (``name
[unit]``) and draws a legend; the arrays it takes are in SI units (m, rad/s,
m/s², s) unless the parameter says otherwise, and each function converts to
the display unit named on its axis (mm, µm, °/s).

Examples
--------
>>> import numpy as np
>>> import matplotlib
>>> matplotlib.use("Agg")
>>> from imuarray import plots
>>> ax = plots.rmse_vs_rate(np.array([10.0, 100.0]), {"perfect positions": np.array([0.2, 0.1])})
>>> ax.get_xlabel()
'angular rate |ω| [°/s]'
"""

from __future__ import annotations

import numpy as np

__all__ = ["new_axes", "rmse_vs_rate", "residual_vs_rate", "position_iterates",
           "error_vs_iterations", "convergence_basin", "position_error_over_time",
           "rms_over_time", "nees",
           "positions_vs_nominal", "scatter_vs_sigma", "residual_histograms",
           "cross_validation", "cost_history", "timing_bars", "accuracy_bars",
           "time_vs_size", "residual_over_time", "readout_delays", "beat_frequencies",
           "position_ellipses"]

_COLORS = ("C0", "C1", "C2", "C3", "C4", "C5", "C6", "C7", "C8", "C9")


def new_axes(ncols=1, *, width=6.0, height=4.2, nrows=1, squeeze=True):
    """A new figure with ``nrows × ncols`` axes (constrained layout).

    Returns
    -------
    ax : Axes or ndarray of Axes
    """
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(nrows, ncols, figsize=(width * ncols, height * nrows),
                           layout="constrained", squeeze=squeeze)
    return ax


def _axes(ax):
    return new_axes() if ax is None else ax


def _finish(ax, xlabel, ylabel, title=None, *, legend=True, loc="best", fontsize="small"):
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(True, which="major", alpha=0.3)
    if legend:
        ax.legend(loc=loc, fontsize=fontsize)
    return ax


# ------------------------------------------------------------------ Figure 2
def rmse_vs_rate(rate, curves, *, bands=None, ax=None, title=None, ylabel=None):
    """RMSE of the angular-velocity estimate against the angular rate.

    Parameters
    ----------
    rate : array_like, shape (n,) — angular rate |ω|, rad/s (shown in °/s)
    curves : dict of label -> array_like, shape (n,)
        RMSE per axis in units of the single-gyroscope σ (dimensionless).
        A label containing "CRB" is drawn as a dashed black line.
    bands : dict of label -> (lo, hi), optional — shaded intervals
    """
    ax = _axes(ax)
    x = np.rad2deg(np.asarray(rate, float))
    for i, (label, y) in enumerate(curves.items()):
        style = dict(color="k", ls="--", lw=1.5) if "CRB" in label else dict(
            marker="o", ms=4, color=_COLORS[i % 10])
        ax.plot(x, np.asarray(y, float), label=label, **style)
        if bands and label in bands:
            lo, hi = bands[label]
            ax.fill_between(x, lo, hi, alpha=0.2, color=style["color"], lw=0)
    ax.set_xscale("log")
    ax.set_yscale("log")
    return _finish(ax, "angular rate |ω| [°/s]",
                   ylabel or "RMSE of ω per axis [single-gyroscope σ]", title)


def residual_vs_rate(rate_edges, curves, *, ax=None, title=None,
                     ylabel="accelerometer residual RMS [accelerometer σ]"):
    """A statistic per bin of angular rate (real data: no ground truth).

    Parameters
    ----------
    rate_edges : array_like, shape (m + 1,) — bin edges of |ω|, rad/s
    curves : dict of label -> array_like, shape (m,) — value per bin (NaN:
        empty bin), in the unit of ``ylabel``
    """
    ax = _axes(ax)
    e = np.rad2deg(np.asarray(rate_edges, float))
    centre = np.sqrt(e[:-1] * e[1:])
    for i, (label, y) in enumerate(curves.items()):
        ax.plot(centre, np.asarray(y, float), marker="s", ms=4, label=label, color=_COLORS[i % 10])
    ax.set_xscale("log")
    ax.set_yscale("log")
    return _finish(ax, "angular rate |ω| [°/s]", ylabel, title)


# ------------------------------------------------------------------ Figure 3
def position_iterates(iterates, truth, *, reference=0, ax=None, title=None, scale=1e3):
    """Iterates of the accelerometer positions in the board's xy-plane.

    Parameters
    ----------
    iterates : array_like, shape (n_iter + 1, K, 3) — positions, m; row 0 is
        the initial guess
    truth : array_like, shape (K, 3) — true positions, m
    reference : int — the triad fixed at the origin (marked)
    scale : float — metres to display unit (1e3: mm)
    """
    ax = _axes(ax)
    P = np.asarray(iterates, float) * scale
    T = np.asarray(truth, float) * scale
    K = P.shape[1]
    for k in range(K):
        if k == reference:
            continue
        c = _COLORS[k % 10]
        ax.plot(P[:, k, 0], P[:, k, 1], "-", color=c, lw=1, marker=".", ms=4, alpha=0.8,
                label="iterates" if k == (1 if reference == 0 else 0) else None)
        ax.plot(P[0, k, 0], P[0, k, 1], "o", mfc="none", mec=c, ms=8,
                label="initial guess" if k == (1 if reference == 0 else 0) else None)
    others = [k for k in range(K) if k != reference]
    ax.plot(T[others, 0], T[others, 1], "k+", ms=14, mew=2, label="true position")
    ax.plot(T[reference, 0], T[reference, 1], "r*", ms=14, label="reference (origin)")
    ax.set_aspect("equal", adjustable="datalim")
    return _finish(ax, "x [mm]", "y [mm]", title)


# ------------------------------------------------------------------ Figure 4
def error_vs_iterations(iterations, errors, *, floors=None, ax=None, title=None, scale=1e3,
                        unit="mm"):
    """Position error against the iteration number, with the CRB as a floor.

    Parameters
    ----------
    iterations : array_like, shape (m,) — iteration numbers (0: initial guess)
    errors : dict of label -> array_like, shape (m,) — RMS position error, m
    floors : dict of label -> float, optional — CRB (RMS σ), m; drawn dashed
        in the colour of the curve with the same label
    """
    ax = _axes(ax)
    it = np.asarray(iterations)
    for i, (label, y) in enumerate(errors.items()):
        c = _COLORS[i % 10]
        ax.plot(it, np.asarray(y, float) * scale, marker="o", ms=3, color=c, label=label)
        if floors and label in floors:
            ax.axhline(floors[label] * scale, color=c, ls="--", lw=1,
                       label=f"CRB, {label}")
    ax.set_yscale("log")
    return _finish(ax, "iteration [-]", f"RMS position error [{unit}]", title)


def convergence_basin(initial_error, fractions, *, ax=None, title=None, scale=1e3):
    """Fraction of converged runs against the size of the initial error.

    Parameters
    ----------
    initial_error : array_like, shape (m,) — norm of each triad's initial
        position error, m (shown in mm)
    fractions : dict of label -> array_like, shape (m,) — in [0, 1]
    """
    ax = _axes(ax)
    x = np.asarray(initial_error, float) * scale
    for i, (label, y) in enumerate(fractions.items()):
        ax.plot(x, 100 * np.asarray(y, float), marker="o", color=_COLORS[i % 10], label=label)
    ax.set_xscale("log")
    ax.set_ylim(-5, 105)
    return _finish(ax, "initial position error per triad [mm]", "converged runs [%]", title)


def cost_history(histories, *, ax=None, title=None):
    """Cost (sum of squared whitened residuals) above its minimum per iteration.

    Parameters
    ----------
    histories : dict of label -> array_like — cost per iteration (row 0:
        the start), dimensionless
    """
    ax = _axes(ax)
    best = min(float(np.min(h)) for h in histories.values())
    for i, (label, h) in enumerate(histories.items()):
        h = np.asarray(h, float)
        ax.plot(np.arange(h.size), np.maximum(h - best, 1e-12 * max(best, 1.0)), marker=".",
                color=_COLORS[i % 10], label=label)
    ax.set_yscale("log")
    ax.set_xscale("symlog", linthresh=10)
    return _finish(ax, "iteration [-]", "cost − lowest cost [-] (χ² units)", title)


# ------------------------------------------------------------- online/batch
def position_error_over_time(time, error, std, *, batch=None, crb=None, ax=None, title=None,
                             scale=1e6, unit="µm", label="EKF error"):
    """One position coordinate's error over time with the filter's ±σ band,
    optionally the batch estimates at checkpoints and the ±CRB σ.

    Parameters
    ----------
    time : array_like, shape (n,) — s
    error : array_like, shape (n,) — estimate minus truth, m
    std : array_like, shape (n,) — the filter's σ, m
    batch : tuple (t, err, std), optional — batch estimate errors and their
        reported σ on the data up to ``t`` (s, m, m), drawn as error bars
    crb : tuple (t, std), optional — CRB σ of the data up to ``t`` (s, m)
    """
    ax = _axes(ax)
    t = np.asarray(time, float)
    e = np.asarray(error, float) * scale
    s = np.asarray(std, float) * scale
    ax.plot(t, e, color="C0", lw=1, label=label)
    ax.fill_between(t, -s, s, color="C0", alpha=0.2, lw=0, label="EKF ±σ")
    if crb is not None:
        tc, sc = np.asarray(crb[0], float), np.asarray(crb[1], float) * scale
        ax.plot(tc, sc, "k--", lw=1, label="±CRB σ")
        ax.plot(tc, -sc, "k--", lw=1)
    if batch is not None:
        tb, eb, sb = (np.asarray(v, float) for v in batch)
        ax.errorbar(tb, eb * scale, yerr=sb * scale, fmt="s", color="C3", ms=5, capsize=3,
                    label="batch error ±σ (data up to t)")
    ax.set_xscale("log")
    return _finish(ax, "time [s]", f"position error [{unit}]", title)


def rms_over_time(curves, *, ax=None, title=None, scale=1e6, unit="µm"):
    """RMS error and σ over the position coordinates against time, log-log.

    Parameters
    ----------
    curves : dict of label -> (t, value) — s, m. Labels containing "batch"
        are drawn as markers, "CRB" dashed black, "σ" dotted.
    """
    ax = _axes(ax)
    for i, (label, (t, v)) in enumerate(curves.items()):
        c = _COLORS[i % 10]
        v = np.asarray(v, float) * scale
        if "CRB" in label:
            ax.plot(t, v, "k--", lw=1.5, label=label)
        elif "batch" in label:
            ax.plot(t, v, "s" if "σ" not in label else "x", color=c, ms=6, label=label)
        else:
            ax.plot(t, v, ":" if "σ" in label else "-", color=c, lw=1.3, label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    return _finish(ax, "time [s]", f"RMS over coordinates [{unit}]", title)


def nees(time, values, *, dof, n_runs, probability=0.95, ax=None, title=None,
         label="average NEES"):
    """Average normalised estimation error squared over ``n_runs`` Monte Carlo
    runs against time, with the two-sided χ² acceptance band.

    Parameters
    ----------
    time : array_like, shape (n,) — s
    values : array_like, shape (n,) — NEES averaged over the runs (dimensionless)
    dof : int — state dimension of the NEES
    n_runs : int — runs averaged (the band is χ²(n_runs·dof)/n_runs)
    """
    from scipy.stats import chi2

    ax = _axes(ax)
    a = (1 - probability) / 2
    lo, hi = chi2.ppf([a, 1 - a], n_runs * dof) / n_runs
    ax.plot(np.asarray(time, float), np.asarray(values, float), lw=1, color="C0", label=label)
    ax.axhspan(lo, hi, color="C2", alpha=0.2, label=f"{100 * probability:g} % χ² band")
    ax.axhline(dof, color="k", ls=":", lw=1, label=f"expected ({dof})")
    ax.set_yscale("log")
    return _finish(ax, "time [s]", "NEES [-]", title)


# ---------------------------------------------------------------- real data
def _ellipse_xy(ax, centre, cov, n_sigma, **kw):
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    t = np.linspace(0, 2 * np.pi, 60)
    circle = np.stack([np.cos(t), np.sin(t)])
    pts = vecs @ (n_sigma * np.sqrt(np.maximum(vals, 0))[:, None] * circle)
    return ax.plot(centre[0] + pts[0], centre[1] + pts[1], **kw)


def positions_vs_nominal(positions, covs, nominal, *, labels=None, n_sigma=2.0, ax=None,
                         title=None, scale=1e6, unit="µm", names=None, reference=0,
                         plane="xy"):
    """Calibrated positions minus the nominal layout in a coordinate plane,
    every triad in its own colour, every run a marker with its ``n_sigma``
    ellipse.

    Parameters
    ----------
    positions : array_like, shape (R, K, 3) — R runs, m
    covs : array_like, shape (R, K, 3, 3) — position covariances, m²
    nominal : array_like, shape (K, 3) — m
    labels : list of str, optional — run names (markers)
    plane : {"xy", "xz", "yz"} — the two board axes shown
    """
    ax = _axes(ax)
    i, j = ("xyz".index(plane[0]), "xyz".index(plane[1]))
    P = np.asarray(positions, float)[..., [i, j]]
    C = np.asarray(covs, float)[..., [i, j], :][..., [i, j]]
    d = (P - np.asarray(nominal, float)[None][..., [i, j]]) * scale
    R, K = P.shape[:2]
    markers = "osD^vP*X"
    for k in range(K):
        if k == reference:
            continue
        c = _COLORS[k % 10]
        for r in range(R):
            ax.plot(d[r, k, 0], d[r, k, 1], markers[r % len(markers)], color=c, ms=5,
                    mfc="none" if r else c)
            _ellipse_xy(ax, d[r, k], C[r, k] * scale ** 2, n_sigma, color=c, lw=0.8, alpha=0.7)
        ax.plot([], [], "s", color=c, label=(names[k] if names else f"IMU {k}"))
    for r in range(R):
        ax.plot([], [], markers[r % len(markers)], color="gray", mfc="none" if r else "gray",
                label=(labels[r] if labels else f"run {r + 1}"))
    ax.plot([], [], "-", color="gray", lw=0.8, label=f"{n_sigma:g}σ ellipse (reported)")
    ax.axhline(0, color="k", lw=0.5)
    ax.axvline(0, color="k", lw=0.5)
    ax.set_aspect("equal", adjustable="datalim")
    a, b = plane[0], plane[1]
    return _finish(ax, f"{a} − nominal {a} [{unit}]", f"{b} − nominal {b} [{unit}]", title,
                   fontsize="x-small", loc="best")


def scatter_vs_sigma(scatter, sigmas, *, ax=None, title=None, scale=1e6, unit="µm"):
    """Run-to-run scatter of each coordinate against the σ the calibration
    reported, with the line of agreement.

    Parameters
    ----------
    scatter : array_like, shape (m,) — run-to-run standard deviation, m
    sigmas : dict of label -> array_like, shape (m,) — reported σ, m
    """
    ax = _axes(ax)
    x = np.asarray(scatter, float) * scale
    lo, hi = x.min(), x.max()
    for i, (label, y) in enumerate(sigmas.items()):
        y = np.asarray(y, float) * scale
        ax.plot(x, y, "o", ms=5, color=_COLORS[i % 10], label=label)
        lo, hi = min(lo, y.min()), max(hi, y.max())
    g = np.geomspace(lo / 1.5, hi * 1.5, 10)
    ax.plot(g, g, "k-", lw=1, label="σ = scatter")
    ax.fill_between(g, g / 2, 2 * g, color="k", alpha=0.08, lw=0, label="within a factor 2")
    ax.set_xscale("log")
    ax.set_yscale("log")
    return _finish(ax, f"run-to-run standard deviation [{unit}]", f"reported σ [{unit}]", title)


def residual_histograms(residuals, *, bins=200, ax=None, title=None, limit=None,
                        quantity="accelerometer residual", unit="m/s²", scale=1.0):
    """Histograms of residuals, log counts.

    Parameters
    ----------
    residuals : dict of label -> array_like — residuals in SI units (m/s²,
        or rad/s for a gyroscope; any shape; NaN ignored); the legend gives
        each one's RMS in the display unit
    limit : float, optional — half-width of the histogram, display unit
    quantity, unit : str — the axis label ``quantity [unit]``
    scale : float — SI to display unit (``180 / π`` for rad/s shown in °/s)
    """
    ax = _axes(ax)
    vals = {k: np.asarray(v, float).ravel() * scale for k, v in residuals.items()}
    vals = {k: v[np.isfinite(v)] for k, v in vals.items()}
    if limit is None:
        limit = max(float(np.percentile(np.abs(v), 99.9)) for v in vals.values())
    edges = np.linspace(-limit, limit, bins + 1)
    for i, (label, v) in enumerate(vals.items()):
        rms = float(np.sqrt(np.mean(v ** 2)))
        ax.hist(v, bins=edges, histtype="step", lw=1.3, color=_COLORS[i % 10],
                label=f"{label} (RMS {rms:.3g} {unit})")
    ax.set_yscale("log")
    return _finish(ax, f"{quantity} [{unit}]", "count [samples·axes]", title)


def residual_over_time(time, curves, *, ax=None, title=None, quantity="accelerometer residual",
                       unit="m/s²", scale=1.0):
    """Residuals against time, one line per label (e.g. one model each).

    Parameters
    ----------
    time : array_like, shape (n,) — s
    curves : dict of label -> array_like, shape (n,) — residual in SI units
        (m/s² or rad/s; NaN: not drawn); the legend gives each one's RMS in
        the display unit
    quantity, unit : str — the y label ``quantity [unit]``
    scale : float — SI to display unit (``180 / π`` for rad/s shown in °/s)
    """
    ax = _axes(ax)
    t = np.asarray(time, float)
    for i, (label, y) in enumerate(curves.items()):
        y = np.asarray(y, float) * scale
        rms = float(np.sqrt(np.nanmean(y ** 2)))
        ax.plot(t, y, lw=0.9, color=_COLORS[i % 10], label=f"{label} (RMS {rms:.3g} {unit})")
    return _finish(ax, "time [s]", f"{quantity} [{unit}]", title)


def readout_delays(time, delays, *, sawtooth=None, weight=None, ax=None, title=None,
                   label="from the gyroscope residual", fit_label="fitted sawtooth",
                   period=None):
    """Read-out age of one chip's readings against time: per-reading
    estimates as dots, the fitted sawtooth as a line over them.

    Parameters
    ----------
    time : array_like, shape (n,) — s
    delays : array_like, shape (n,) — per-reading age estimates, s (shown in ms)
    sawtooth : array_like, shape (n,), optional — the fitted age at ``time``, s;
        drawn as a line broken at its wraps
    weight : array_like, shape (n,), optional — readings with weight 0 (no
        estimate) are left out
    period : float, optional — the sawtooth's period, s: the y axis is then
        limited to a quarter period either side of ``[0, period]``
    """
    ax = _axes(ax)
    t = np.asarray(time, float)
    d = np.asarray(delays, float)
    keep = np.isfinite(d) if weight is None else (np.asarray(weight, float) > 0) & np.isfinite(d)
    ax.plot(t[keep], d[keep] * 1e3, ".", ms=2, color="C0", alpha=0.6, label=label)
    if sawtooth is not None:
        s = np.asarray(sawtooth, float) * 1e3
        jumps = np.flatnonzero(np.abs(np.diff(s)) > 0.5 * (np.nanmax(s) - np.nanmin(s)))
        ts, ss = np.insert(t, jumps + 1, np.nan), np.insert(s, jumps + 1, np.nan)
        ax.plot(ts, ss, "-", color="C3", lw=1.3, label=fit_label)
    if period is not None:
        ax.set_ylim(-0.25 * period * 1e3, 1.25 * period * 1e3)
    return _finish(ax, "time [s]", "read-out age τ [ms]", title, fontsize="x-small")


def beat_frequencies(beat, beat_std, *, labels=None, names=None, relative=False, ax=None,
                     title=None):
    """Beat frequency of every chip's read-out sawtooth in every run, ±σ.

    Parameters
    ----------
    beat, beat_std : array_like, shape (R, K) — Hz, R runs, K chips
    labels : list of str, optional — run names (one colour each)
    names : list of str, optional — chip names (x ticks)
    relative : bool — show each chip's beat minus its mean over the runs,
        in mHz (the run-to-run agreement), instead of the beats in Hz
    """
    ax = _axes(ax)
    b = np.asarray(beat, float)
    sd = np.asarray(beat_std, float)
    R, K = b.shape
    scale, unit = (1e3, "mHz") if relative else (1.0, "Hz")
    y = (b - b.mean(axis=0, keepdims=True)) if relative else b
    x = np.arange(K)
    w = 0.6 / max(R, 1)
    for r in range(R):
        ax.errorbar(x + (r - (R - 1) / 2) * w, y[r] * scale, yerr=sd[r] * scale, fmt="o", ms=4,
                    capsize=2, color=_COLORS[r % 10],
                    label=(labels[r] if labels else f"run {r + 1}"))
    ax.set_xticks(x, names if names else [f"IMU {k}" for k in range(K)])
    if relative:
        ax.axhline(0.0, color="k", lw=0.6)
    what = "beat ν − its mean over the runs" if relative else "beat frequency ν"
    return _finish(ax, "chip [-]", f"{what} [{unit}]", title, fontsize="x-small")


def position_ellipses(models, *, imu, centre, n_sigma=(1.0, 2.0), labels=None, ax=None,
                      title=None, scale=1e6, unit="µm", plane="xy"):
    """One IMU's position in a coordinate plane from several runs and
    several models: a marker per run and model, its σ ellipses, every model
    in its own colour.

    Parameters
    ----------
    models : dict of label -> (positions, covs) — positions (R, K, 3), m,
        and their covariances (R, K, 3, 3), m², of R runs
    imu : int — the IMU shown
    centre : array_like, shape (3,) — subtracted from the positions, m
        (e.g. the mean over the runs of one model)
    n_sigma : tuple of float — the ellipses drawn (solid, then dashed)
    labels : list of str, optional — run names (markers)
    plane : {"xy", "xz", "yz"} — the two board axes shown
    """
    ax = _axes(ax)
    i, j = ("xyz".index(plane[0]), "xyz".index(plane[1]))
    c0 = np.asarray(centre, float)[[i, j]]
    markers = "osD^vP*X"
    styles = ("-", "--", ":")
    R = 0
    for m, (label, (P, C)) in enumerate(models.items()):
        col = _COLORS[m % 10]
        p = (np.asarray(P, float)[:, imu, [i, j]] - c0) * scale
        c = np.asarray(C, float)[:, imu][:, [i, j]][:, :, [i, j]] * scale ** 2
        R = max(R, p.shape[0])
        for r in range(p.shape[0]):
            ax.plot(p[r, 0], p[r, 1], markers[r % len(markers)], color=col, ms=5,
                    mfc=col if r == 0 else "none")
            for q, ns in enumerate(n_sigma):
                _ellipse_xy(ax, p[r], c[r], ns, color=col, lw=0.8, alpha=0.7,
                            ls=styles[q % len(styles)])
        ax.plot([], [], "s", color=col, label=label)
    for r in range(R):
        ax.plot([], [], markers[r % len(markers)], color="gray", mfc="gray" if r == 0 else "none",
                label=(labels[r] if labels else f"run {r + 1}"))
    for q, ns in enumerate(n_sigma):
        ax.plot([], [], styles[q % len(styles)], color="gray", lw=0.8, label=f"{ns:g}σ ellipse")
    ax.set_aspect("equal", adjustable="datalim")
    a, b = plane[0], plane[1]
    return _finish(ax, f"{a} − centre [{unit}]", f"{b} − centre [{unit}]", title,
                   fontsize="x-small")


def cross_validation(matrix, *, row_labels, col_labels, baseline=None,
                     baseline_label="nominal layout, no calibration", ax=None, title=None,
                     ylabel="accelerometer residual RMS [m/s²]"):
    """Grouped bars: the residual on each evaluation run (columns) of the
    calibration from each run (rows), with an optional baseline per run.

    Parameters
    ----------
    matrix : array_like, shape (R_cal, R_eval) — residual RMS, m/s²;
        ``matrix[i, j]``: calibrated on run i, evaluated on run j
    baseline : array_like, shape (R_eval,), optional
    """
    ax = _axes(ax)
    M = np.asarray(matrix, float)
    nr, nc = M.shape
    groups = nr + (baseline is not None)
    w = 0.8 / groups
    x = np.arange(nc)
    for i in range(nr):
        ax.bar(x + (i - (groups - 1) / 2) * w, M[i], w, color=_COLORS[i % 10],
               label=f"calibrated on {row_labels[i]}")
    if baseline is not None:
        ax.bar(x + (nr - (groups - 1) / 2) * w, np.asarray(baseline, float), w, color="0.6",
               hatch="//", label=baseline_label)
    ax.set_xticks(x, col_labels)
    top = np.nanmax(M) if baseline is None else max(np.nanmax(M), np.nanmax(baseline))
    ax.set_ylim(0, 1.45 * top)  # room for the legend above the bars
    _finish(ax, "evaluation run [-]", ylabel, title, legend=False)
    ax.legend(loc="upper center", ncol=3, fontsize="x-small")
    return ax


# -------------------------------------------------------------------- peers
def timing_bars(times, *, ax=None, title=None, unit="s", log=True):
    """Horizontal bars of run times.

    Parameters
    ----------
    times : dict of label -> float — seconds (or the unit given)
    """
    ax = _axes(ax)
    labels = list(times)
    v = np.array([times[k] for k in labels], float)
    y = np.arange(len(labels))
    for i in range(len(labels)):
        ax.barh(y[i], v[i], color=_COLORS[i % 10], label=f"{labels[i]}: {v[i]:.3g} {unit}")
    ax.set_yticks(y, labels)
    ax.invert_yaxis()
    if log:
        ax.set_xscale("log")
    return _finish(ax, f"time [{unit}]", "implementation [-]", title, fontsize="x-small")


def accuracy_bars(values, *, ylabel, ax=None, title=None, reference=None,
                  reference_label="CRB"):
    """Vertical bars of one accuracy figure per implementation, with an
    optional reference level (e.g. the CRB).

    Parameters
    ----------
    values : dict of label -> float — in the unit of ``ylabel``
    """
    ax = _axes(ax)
    labels = list(values)
    v = np.array([values[k] for k in labels], float)
    x = np.arange(len(labels))
    for i in range(len(labels)):
        ax.bar(x[i], v[i], color=_COLORS[i % 10], label=f"{labels[i]}: {v[i]:.4g}")
    if reference is not None:
        ax.axhline(reference, color="k", ls="--", lw=1, label=f"{reference_label}: {reference:.4g}")
    ax.set_xticks(x, labels, rotation=15)
    top = np.nanmax(v) if reference is None else max(np.nanmax(v), reference)
    ax.set_ylim(0, 1.4 * top)  # room for the legend above the bars
    return _finish(ax, "implementation [-]", ylabel, title, fontsize="x-small", loc="upper center")


def time_vs_size(sizes, times, *, ax=None, title=None, xlabel="moving samples [-]",
                 unit="s"):
    """Run time against problem size, log-log, one line per implementation.

    Parameters
    ----------
    sizes : array_like, shape (m,)
    times : dict of label -> array_like, shape (m,) — in ``unit`` (NaN: not run)
    """
    ax = _axes(ax)
    x = np.asarray(sizes, float)
    for i, (label, y) in enumerate(times.items()):
        ax.plot(x, np.asarray(y, float), marker="o", color=_COLORS[i % 10], label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    return _finish(ax, xlabel, f"time [{unit}]", title)
