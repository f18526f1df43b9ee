"""``calibrate``: the batch self-calibration of an inertial sensor array.

How a run goes (each step logged at INFO):

1. Split the log into static poses and motion (``log.pose`` if it has
   one, else :func:`imuarray.datasets.segment_static`). The positions model
   fits the moving samples; the full model fits both.
2. Noise levels: from the scatter of the readings within the static poses
   (pooled over poses and axes, per triad), unless given. A log without a
   static phase gets them from the residuals: a first solve with provisional
   levels, the levels re-estimated from its residual RMS, a second solve.
3. Initial estimate with no guess (``initial=None``): for the full model,
   gravity per pose from the mean over triads, then every accelerometer's
   gain and bias by linear least squares over the poses and the gyroscope
   biases as the static means; then the positions in closed form
   (:func:`.solvers.closed_form_positions`: differencing every
   accelerometer against the reference removes ``s``).
4. The ML motion of every sample given that estimate, then the solver
   (``"gauss-newton"``: joint LM with the motion eliminated by the Schur
   complement; ``"alternating"``: ML motion given the parameters and least
   squares parameters given the motion, in turn).
5. Optional robust second pass (``trim=c``): the moving accelerometer
   readings whose residual exceeds c × their triad's residual RMS on any
   axis are left out, and the problem solved again from the first solution.
6. Uncertainty from the reduced information at the optimum (the sandwich
   leverage-corrected per score block where affordable, see
   ``covariance``), and the excitation report from the same matrix.
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from imuarray.calibration._inputs import noise_levels, problem_data, split_poses
from imuarray.calibration._motion_blocks import motion_from_partial_gyros
from imuarray.calibration._pages import small_pages
from imuarray.calibration._sandwich import sandwich_covariance
from imuarray.calibration._trim import check_trim, trim_accel
from imuarray.calibration.axis_points import (check_weights, report_axis_offsets,
                                              resolve_axis_offsets, with_axis_offsets)
from imuarray.calibration.crb import advice, excitation_report, position_information
from imuarray.calibration.problem import Layout, Params, reduced_covariance
from imuarray.calibration.result import MODELS, Calibration, CalibrationError
from imuarray.calibration.timing import calibrate_with_timing, check_timing
from imuarray.calibration import solvers
from imuarray.fusion._threads import one_blas_thread
from imuarray.fusion.model import GRAVITY

log = logging.getLogger(__name__)

__all__ = ["calibrate"]

METHODS = ("gauss-newton", "alternating")
COVARIANCES = ("sandwich", "white")

#: Relative cost decrease at which the read-out timing's intermediate
#: calibrations stop (the last one uses ``tol``): they only feed the next
#: timing estimate, each started from the one before. On the five MIMU4444
#: runs the intermediate pass then takes two Gauss–Newton iterations (at
#: 1e-4: three) and, with :data:`FIRST_PASS_TOL`, the final positions lie
#: 0.07–0.16 µm RMS (at most 0.04 σ) from those of a first pass to ``tol``
#: and the intermediate at 1e-4; the run-to-run scatter is the same (11.70
#: against 11.68 µm RMS) (benchmarks/RESULTS_timing.md, "The timed
#: calibrate against the bare one").
PASS_TOL = 1e-2

#: The same for the first calibration when the timing may follow (it is
#: then only the timing's start; where the timing is left out its solve goes
#: on to ``tol``). It starts from the closed form, far from the optimum:
#: at 1e-2 a simulated hand-held record with per-reading stamps
#: (``tests/test_reading_times.py``) stops after a step of small relative
#: decrease and ends 176 µm from the truth instead of 128. On the MIMU4444
#: runs it takes two iterations (to ``tol``: five).
FIRST_PASS_TOL = 1e-3


def _segments(n, rate, seconds, minimum=30):
    """Time segments for the sandwich: ``seconds`` long, but at least
    ``minimum`` segments when the record is short."""
    length = max(1, min(int(round(seconds * rate)), n // minimum))
    return np.arange(n) // length, int(np.ceil(n / length))


def calibrate(log_, *, model="positions", method="gauss-newton", reference=0, initial=None,
              accel_std=None, gyro_std=None, max_iter=None, tol=1e-10, progress=False,
              gravity=GRAVITY, covariance="sandwich", segment_seconds=0.5,
              excitation_threshold=1e-3, workers=None, trim=None, timing="auto",
              axis_masks=False, axis_offsets="board", weights="auto"):
    """Calibrate an inertial sensor array from ordinary motion of the board.

    Parameters
    ----------
    log_ : imuarray.datasets.ArrayLog
        Readings in SI units and the board frame.
    model : {"positions", "full"}
        ``"positions"``: the accelerometer positions (the readings are taken
        as free of gain and bias errors, e.g. already corrected).
        ``"full"``: also a gain/misalignment matrix and a bias per
        accelerometer and gyroscope triad, from the static poses and the
        motion. Gauge: see :mod:`imuarray.calibration.problem`.
    method : {"gauss-newton", "alternating"}
        The joint solver, or the alternating scheme (ML motion given
        the parameters, least squares parameters given the motion).
    reference : int, keyword-only
        The accelerometer triad fixed at the origin.
    initial : array_like, shape (K, 3), optional
        Initial positions, m. Default: the closed-form estimate.
    accel_std, gyro_std : float or array_like, optional
        Noise per axis and sample (m/s², rad/s). Default: estimated.
    max_iter : int, optional
        Default 30 for Gauss–Newton, 2000 for the alternating scheme.
    tol : float
        Stop when the relative cost decrease per iteration is below this.
    progress : bool
        Show a progress bar with the cost per iteration on stderr.
    gravity : float
        Known magnitude of gravity, m/s² (full model).
    covariance : {"sandwich", "white"}
        Which σ to report. ``"white"``: the inverse Fisher information of
        the white-noise model. ``"sandwich"``: corrected for the misfit,
        ``S⁻¹ (Σ_b g_b g_bᵀ) S⁻¹`` over the reduced scores ``g_b`` summed in
        time segments of ``segment_seconds`` (errors correlated within a
        segment are accounted for) and, in the full model, one block per
        static pose; on data that fit the model the two agree. With few
        blocks against the parameters the plain sum is biased low (each
        block's score is shrunk by its own leverage ``H_b = S_b S⁻¹``; the
        meat's rank is at most the number of blocks): every block's score is
        therefore scaled by ``(I − H_b)⁻¹`` (CR3, the linearised
        delete-one-block jackknife; :mod:`imuarray.calibration._sandwich`).
        Rule: the correction is made when its operator fits in memory,
        ``9 × n_dynamic × P ≤ 2²⁵`` doubles (256 MB; P sensor parameters:
        the full model of an 8-IMU board up to about 17,000 moving samples,
        of a 32-IMU board up to about 4,300, the positions model of 32 IMUs
        up to about 39,000); beyond, the blocks are many, the plain sum is
        reported and ``sigma`` says so. ``metadata["uncorrected_sandwich_position_std_m"]``
        holds the plain sum's position σ. Error/σ RMS over seeded
        simulations (``benchmarks/README.md``, 40 runs per efficiency
        configuration: 8 and 32 IMUs, 2 and 20 s, both models): 0.93–1.07
        corrected, 1.02–1.31 plain. The correction adds
        0.2–0.8 s to an 8-IMU full calibration (2–20 s of motion) and
        1.5–3 s to a 32-IMU one, one to two times its time. With read-out
        timing either σ is widened per coordinate by what estimating the
        timing costs, ``√(timed bound / Eq. 1's bound)``
        (:func:`~imuarray.calibration.timed_crb.timing_sigma_factor`,
        ``metadata["timing_position_std_factor"]``; 1.12–1.14 median on the
        MIMU4444 runs; without the misfit weights the ratio of the two
        sandwiches under the misfit those weights model): error/σ RMS
        1.01–1.14 on simulated timed readings
        (``benchmarks/RESULTS_timing_efficiency.md``).
    excitation_threshold : float
        A position coordinate whose predicted σ exceeds this (m) is reported
        as not excited, and the calibration refused.
    workers : int, optional
        Threads for the solver's passes over the samples (the ML motion, the
        positions model's accumulations); default: the cores this process
        may use, at most 4 (:func:`imuarray.calibration._chunks.default_workers`).
        The result does not depend on it: the samples are cut into the same
        chunks whatever the count, and their sums added in the same order.
        BLAS stays at one thread.
    trim : float, optional
        Off by default (None). A number ``c > 1`` adds a robust second
        pass: after the first solve, every moving accelerometer reading
        whose residual ``y − (T u + b)`` exceeds ``c`` times its triad's
        residual RMS (per axis, over that triad's moving readings) on any
        axis is marked invalid; a sample left without its reference
        accelerometer or with fewer than 3 accelerometers is dropped (the
        rule the first pass uses); the problem is solved again, started
        from the first solution. Gyroscope readings and the static poses are
        never trimmed. σ, the residual RMS, ``n_dynamic``, ``iterations``
        (both passes) and ``cost_history`` (both passes; the second pass's
        cost is over fewer readings) are those of the trimmed problem;
        ``metadata["trim"]``, ``metadata["trimmed_accel_readings"]`` (readings
        marked invalid) and ``metadata["trimmed_samples"]`` (samples dropped)
        say what was left out. On the five real MIMU4444 recordings ``trim=2``
        took the run-to-run position scatter from 53 to 32 µm (median per
        coordinate) at about 3× the time (``benchmarks/README.md``);
        on data that fit the model ``trim=3`` leaves out about 1 % of the
        readings (the Gaussian tails) and moves the positions by about a
        quarter of σ.
    timing : {"auto", "on", "off"} or bool
        Per-chip read-out timing (:mod:`imuarray.calibration.timing`): each
        chip's readings taken at its own instant, a sawtooth delay per chip
        (phase and beat frequency) and one accelerometer-to-gyroscope lag
        ``c``. ``"on"`` (True) estimates it: the readings are corrected at
        first order with the fitted timing terms and calibrated again, twice
        (:data:`~imuarray.calibration.timing.TIMING_PASSES`; ``trim`` applies
        to the last pass); ``cal.timing`` reports every
        chip's phase and beat and ``c`` with σ. ``"auto"`` (default) does so
        when it is identifiable (one gyroscope per accelerometer, fast motion,
        and the sawtooth explains at least a fifth of the gyroscope residual
        beyond a null test) and otherwise returns the calibration without
        timing unchanged. ``"off"`` (False) never. On the five real MIMU4444
        recordings, without the offsets and the weights, it takes the
        run-to-run position scatter from 53 to 28 µm (median per coordinate;
        ``benchmarks/RESULTS_timing.md``); with them (the default), to 9–10 µm
        (``benchmarks/RESULTS_axis_offsets.md``) at 1.8× the CPU time of the
        calibration without any of the three (1.67–1.92× over the runs;
        ``benchmarks/RESULTS_timing.md``, "The default's time with its σ
        widened for the timing"). Each pass after the first starts from the one before; the
        first and the intermediate ones stop at :data:`FIRST_PASS_TOL` and
        :data:`PASS_TOL`.
    axis_masks : bool
        Off by default: a triad with one axis at the rail is left out whole,
        a sample without a fully valid gyroscope dropped. True fits the valid
        axes of partly valid triads (``log.gyro_axis_valid``; accelerometer
        axes in the full model only) and keeps a sample without a fully valid
        gyroscope when its motion is determined
        (:func:`imuarray.calibration._motion_blocks.motion_from_partial_gyros`);
        Gauss–Newton only; with ``timing``, the first pass only.
        ``metadata["partial_gyro_samples"]`` counts those samples. Simulated
        hand-held motion with the MIMU4444 rails: 13–25 % more samples, position
        RMSE 9 % lower, at the bound with the same masks. The five real runs
        (``timing="off"``): scatter unchanged (51 against 53 µm median), every
        run's positions moved by a common ~55 µm, as fast samples move them
        under a model without read-out timing (``benchmarks/RESULTS_axis_masks.md``).
    axis_offsets : {"board", "off"} or array_like, shape (K, 3, 3)
        Per-axis sensing points (:mod:`imuarray.calibration.axis_points`):
        axis ``a`` of accelerometer triad ``k`` senses at ``r_k + δ_ka``
        (the accelerometer size effect). ``"board"`` (default) takes the
        board's (``log.board.axis_offsets``; none when it has none, and the
        calibration is then the one without them, bit for bit); ``"off"``
        none; an array (m, board frame, ``[triad, board axis, xyz]``) those.
        What they add is removed from the readings at every pass's motion
        (after a first pass without them when the timing is off or not
        identifiable); the positions are then each triad's reference point.
        ``cal.axis_offsets`` reports them; with the board's σ,
        ``metadata["axis_offset_position_std_m"]`` (K, 3) gives what that σ
        moves the positions by, a systematic error common to every
        recording calibrated with the same board data, which ``position_cov``
        (this recording's) leaves out. The real MIMU4444 loader's board
        carries the offsets measured over the shared recordings
        (``benchmarks/RESULTS_axis_offsets.md``).
    weights : {"auto", "off"}
        Per-sample misfit weights (:func:`~imuarray.calibration.axis_points.misfit_weights`):
        ``"auto"`` (default) weights the last pass of a calibration with
        read-out timing (full model, Gauss–Newton, no ``trim``) by the
        inverse of each sample's misfit, averaged over samples of like
        ``|ω|``, ``|ω̇|``; ``"off"`` never. ``metadata["misfit_weights"]``
        gives their range.

    Returns
    -------
    Calibration

    Raises
    ------
    CalibrationError
        When the motion does not determine the positions (naming the weak
        directions and the motion that would fix them), or too little data.
    ValueError
        On bad arguments.

    Examples
    --------
    >>> from imuarray.datasets import mimu4444, simulate
    >>> log_ = simulate(mimu4444(corners=True), duration=8.0, rate=100.0, seed=1, n_poses=0)
    >>> cal = calibrate(log_, accel_std=0.04, gyro_std=0.0035)
    >>> cal.converged, cal.positions.shape
    (True, (8, 3))
    """
    # The work is many small products: threaded BLAS only adds contention
    # on these 2-core machines (measured: a real run 36 s → 22 s). Its
    # temporaries on ordinary pages: a fresh huge page can cost the kernel a
    # compaction (calibration/_pages.py).
    mode = check_timing(timing)
    with one_blas_thread(), small_pages():
        def run(lg, trim_, start=None, final=True, defer_sandwich=False, sample_weights=None,
                provisional=False):
            # the timing's intermediate passes start from the previous
            # calibration and need no sandwich: only the last one is reported.
            # A pass started from ``start`` has its static poses (its readings
            # corrected in the motion only): their noise levels are start's
            a_std, g_std = accel_std, gyro_std
            if start is not None and start.metadata.get("noise_from") != "residuals":
                a_std = start.accel_std if a_std is None else a_std
                g_std = start.gyro_std if g_std is None else g_std
            return _calibrate(lg, model=model, method=method, reference=reference,
                              initial=initial, accel_std=a_std, gyro_std=g_std,
                              max_iter=max_iter, tol=tol if final else max(tol, PASS_TOL),
                              progress=progress, gravity=gravity,
                              covariance=covariance if final else "white",
                              segment_seconds=segment_seconds,
                              excitation_threshold=excitation_threshold, workers=workers,
                              trim=trim_, start=start, axis_masks=axis_masks,
                              defer_sandwich=defer_sandwich, sample_weights=sample_weights,
                              provisional_tol=max(tol, FIRST_PASS_TOL) if provisional else None)

        offsets, offset_std = resolve_axis_offsets(log_, axis_offsets)
        use_weights = check_weights(weights, model=model, method=method, trim=trim)
        if mode == "off":
            if offsets is None:
                return run(log_, trim)
            first = run(log_, None, final=False)
            return with_axis_offsets(log_, first, run, offsets, offset_std, trim=trim)
        if getattr(log_, "pose", False) is None and hasattr(log_, "with_pose"):
            # the static poses found once, for the first pass and the timing's
            from imuarray.datasets import segment_static

            log_ = log_.with_pose(segment_static(log_).pose)
        # the first pass untrimmed when timing is on: trimming belongs to the
        # last pass, after the timing terms are out of the residuals. It
        # stops at FIRST_PASS_TOL (it only starts the timing); when it is the
        # result (the timing left out) finish() takes its solve on to tol and
        # adds the sandwich.
        first, finish = run(log_, None, defer_sandwich=True,
                            provisional=method == "gauss-newton")
        out = calibrate_with_timing(log_, first, run, mode=mode, trim=trim, axis_offsets=offsets,
                                    axis_offset_std=offset_std, weights=use_weights)
        if out is not first:
            return report_axis_offsets(out, offsets, offset_std)
        if offsets is not None:
            return with_axis_offsets(log_, first, run, offsets, offset_std, trim=trim)
        return run(log_, trim) if trim is not None else finish()


def _calibrate(log_, *, model, method, reference, initial, accel_std, gyro_std, max_iter, tol,
               progress, gravity, covariance, segment_seconds, excitation_threshold, workers,
               trim=None, axis_masks=True, start=None, sample_weights=None,
               defer_sandwich=False, provisional_tol=None):
    """One calibration of ``log_`` (see :func:`calibrate`); ``start``: a
    :class:`Calibration` of the same board in the same gauge (the previous
    pass of the read-out timing's iteration) whose positions and intrinsics
    start the solver instead of the closed form, its excitation already
    checked. ``sample_weights``: experimental, full model and Gauss–Newton
    only, no ``trim``: ``(accel, gyro)``, each of shape (n_samples,) of the
    log, the factor on the inverse variance of every accelerometer
    (gyroscope) reading of a sample (:class:`.problem.Data`).

    ``defer_sandwich``: return ``(cal, finish)`` instead, ``cal`` with the
    white-noise σ and ``finish()`` the calibration as ``covariance`` asks
    (the same as without ``defer_sandwich``), for a caller that may not
    need the sandwich (the read-out timing's first pass).
    ``provisional_tol`` (Gauss–Newton, with ``defer_sandwich``): ``cal``'s
    last solve stops at this looser tolerance, and ``finish()`` takes it on
    to ``tol`` from there (:func:`.solvers.gauss_newton`'s ``resume``: the
    calibration the same as without ``provisional_tol``)."""
    reference, max_iter, trim = _check_arguments(
        log_, model=model, method=method, covariance=covariance, reference=reference,
        max_iter=max_iter, workers=workers, trim=trim, tol=tol, gravity=gravity,
        segment_seconds=segment_seconds)
    full = model == "full"
    K, G = log_.n_accel, log_.n_gyro
    nominal_r = getattr(getattr(log_, "board", None), "positions", None)
    # 1. static poses and motion
    split = split_poses(log_, reference, full=full,
                         axis_masks=bool(axis_masks) and method == "gauss-newton")
    # 2. noise levels
    a_std, g_std, from_residuals = noise_levels(log_, split, accel_std, gyro_std)
    data, t_dyn = problem_data(log_, split, a_std, g_std, gravity=gravity, full=full)
    if sample_weights is not None:
        _set_sample_weights(data, split, sample_weights, full=full, method=method, trim=trim,
                            n=log_.n_samples)
    layout = Layout(K, G, full=full, reference=reference)
    if initial is not None:
        initial = _check_initial(initial, K)
    names = [f"index {k}" for k in range(K)]
    if start is None:
        _refuse_unexcited_start(data, t_dyn, nominal_r, initial, reference=reference,
                                threshold=excitation_threshold, names=names, workers=workers)
    # 3. initial estimate
    prm, g = _initial_estimate(data, t_dyn, None if start is not None else initial,
                               reference=reference, full=full, start=start)
    # 4. and 5. solve, then the optional robust second pass
    seg_id, n_seg = _segments(data.n, log_.rate, segment_seconds)
    seg_length_s = data.n / n_seg / log_.rate
    provisional = (provisional_tol is not None and defer_sandwich and method == "gauss-newton"
                   and provisional_tol > tol)
    data, st, rep, seg_id, trimmed, last = _solve_passes(
        data, prm, g, layout, method=method, full=full, reference=reference, max_iter=max_iter,
        tol=tol, progress=progress, seg_id=seg_id, n_seg=n_seg, from_residuals=from_residuals,
        trim=trim, workers=workers, last_tol=provisional_tol if provisional else tol)
    # 6. uncertainty and excitation
    def result(cov, st, rep):
        return _result(log_, data, st, rep, layout, model=model, method=method,
                       reference=reference, covariance=cov, seg_id=seg_id, n_seg=n_seg,
                       seg_length_s=seg_length_s, threshold=excitation_threshold, names=names,
                       workers=workers, from_residuals=from_residuals, trimmed=trimmed)

    def finish():
        st_, rep_ = st, rep
        if provisional and last.stopped_at_tol and last.iterations < max_iter:
            # on to tol from where the provisional solve stopped
            st_, more = solvers.gauss_newton(data, st, layout, full=full,
                                             max_iter=max_iter - last.iterations, tol=tol,
                                             workers=workers, resume=last)
            more.cost_history = more.cost_history[1:]  # its start is rep's last
            rep_ = _continue_report(replace(rep, cost_history=list(rep.cost_history)), more)
            log.info("%s, on to tol=%g: %d iterations, converged=%s (%s)", method, tol,
                     rep_.iterations, rep_.converged, rep_.reason)
        return result(covariance, st_, rep_)

    if defer_sandwich:
        return result("white", st, rep), finish
    return result(covariance, st, rep)


def _check_arguments(log_, *, model, method, covariance, reference, max_iter, workers, trim,
                     tol, gravity, segment_seconds):
    """Refuse bad arguments (ValueError) and a log no calibration can use
    (CalibrationError) before any work; returns ``reference`` as an int,
    ``max_iter`` with its default and ``trim`` as a float or None."""
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}; got {model!r}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}; got {method!r}")
    if covariance not in COVARIANCES:
        raise ValueError(f"covariance must be one of {COVARIANCES}; got {covariance!r}")
    if not all(hasattr(log_, a) for a in ("accel", "gyro", "accel_valid", "gyro_valid", "time")):
        raise ValueError(
            f"calibrate needs an imuarray.datasets.ArrayLog; got {type(log_).__name__} "
            "(build one with ArrayLog(time, accel, gyro, board=...) or read a file with "
            "load_mimu4444 / read_mcap)")
    K = log_.n_accel
    if isinstance(reference, bool) or not isinstance(reference, (int, np.integer)) \
            or not 0 <= reference < K:
        raise ValueError(f"reference={reference!r} is not an accelerometer index in 0..{K - 1}")
    reference = int(reference)
    if K < 3:
        raise CalibrationError(
            f"the log has {K} accelerometer triad(s); at least 3 non-collinear ones are "
            "needed to determine the motion")
    if max_iter is None:
        max_iter = 30 if method == "gauss-newton" else 2000
    if not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be a positive integer; got {max_iter!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, (int, np.integer))
                                or workers < 1):
        raise ValueError(f"workers must be a positive integer (threads) or None; got {workers!r}")
    trim = check_trim(trim)
    for name, value in (("tol", tol), ("gravity", gravity), ("segment_seconds", segment_seconds)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive finite number; got {value!r}")
    nominal_r = getattr(getattr(log_, "board", None), "positions", None)
    if nominal_r is not None and _collinear(np.asarray(nominal_r, float)):
        raise CalibrationError(
            "the board's accelerometers are collinear (all on one line): the rotation about "
            "that line and the positions across it are not identifiable; an array needs at "
            "least 3 accelerometers that are not on one line")
    return reference, max_iter, trim


def _set_sample_weights(data, split, weights, *, full, method, trim, n):
    """Put the per-sample weights ``(accel (n,), gyro (n,))`` of the log's
    samples on the problem's ``data`` (its moving samples)."""
    if not full or method != "gauss-newton" or trim is not None:
        raise ValueError("sample_weights need model='full', method='gauss-newton' and no trim")
    idx = np.flatnonzero(split.usable)
    for name, w in zip(("accel_weight", "gyro_weight"), weights):
        w = np.asarray(w, float)
        if w.shape != (n,) or not np.all(np.isfinite(w) & (w > 0)):
            raise ValueError(f"sample_weights must be two arrays of {n} positive finite numbers "
                             f"(one per sample of the log); got shape {w.shape}")
        setattr(data, name, w[idx])


def _refuse_unexcited_start(data, t_dyn, nominal_r, initial, *, reference, threshold, names,
                            workers):
    """Excitation before solving: the information of the positions at the
    nominal layout (or the initial guess) and the gyroscopes' motion. An
    unexcited direction would let the solver wander (and bias the rest).
    ``initial``: checked (:func:`_check_initial`) or None."""
    K, G = data.accel.shape[1], data.gyro.shape[1]
    w_g, dw_g, good = solvers.gyro_motion(data.gyro, t_dyn, data.gyro_valid)
    # at the nominal layout when the board has one: a far initial guess can
    # look unexcited where the solver would still find the optimum
    r_check = nominal_r if nominal_r is not None else initial
    if r_check is not None and np.shape(r_check) == (K, 3) and good.sum() >= 3:
        S0 = position_information(w_g[good], dw_g[good], np.asarray(r_check, float),
                                  accel_std=data.accel_std, gyro_std=data.gyro_std, n_gyro=G,
                                  reference=reference, accel_valid=data.accel_valid[good],
                                  gyro_valid=data.gyro_valid[good], workers=workers)
        _refuse_unexcited(excitation_report(S0, Layout(K, G, full=False, reference=reference),
                                            threshold=threshold, names=names), threshold)


def _check_initial(initial, K):
    """``initial`` as finite, non-collinear positions (K, 3), m."""
    initial = np.asarray(initial, float)
    if initial.shape != (K, 3) or not np.all(np.isfinite(initial)):
        raise ValueError(f"initial must be finite positions of shape ({K}, 3) in metres")
    if _collinear(initial):
        raise ValueError("initial positions are collinear or coincide (e.g. all zero): give "
                         "the nominal layout, or initial=None for the closed-form start")
    return initial


def _initial_estimate(data, t_dyn, initial, *, reference, full, start=None):
    """Step 3: the start of the solver, ``(Params, g)``: the intrinsics and
    gravity per pose from the poses (full model; ``g`` None otherwise), the
    positions from ``initial`` (checked; made relative to the reference)
    or in closed form; with ``start`` (a Calibration), its positions and
    intrinsics, and gravity from the poses."""
    K, G = data.accel.shape[1], data.gyro.shape[1]
    g = None
    if full:
        prm, g = solvers.intrinsics_from_poses(data, reference=reference)
    else:
        prm = Params.identity(np.zeros((K, 3)), G)
    if start is not None:
        return Params(np.array(start.positions, float),
                      *(getattr(prm, f) if getattr(start, a) is None
                        else np.array(getattr(start, a), float)
                        for f, a in (("Ta", "accel_gain"), ("ba", "accel_bias"),
                                     ("Tg", "gyro_gain"), ("bg", "gyro_bias")))), g
    if initial is None:
        ya, yg = solvers.corrected(data, prm)
        r0 = solvers.closed_form_positions(ya, yg, t_dyn, data.accel_valid, data.gyro_valid,
                                           reference=reference)
    else:
        r0 = initial - initial[reference]
    return Params(r0, prm.Ta, prm.ba, prm.Tg, prm.bg), g


def _solve_passes(data, prm, g, layout, *, method, full, reference, max_iter, tol, progress,
                  seg_id, n_seg, from_residuals, trim, workers, last_tol=None):
    """Steps 4 and 5: the solve; again with noise levels from its residuals
    when none were known; again on the trimmed readings with ``trim``; the
    last of these solves stops at ``last_tol`` (``tol`` when None).
    Gauss–Newton hands back its last accumulation, with the reduced scores
    per time segment that step 6 needs. Returns ``(data, st, rep, seg_id,
    trimmed, last)``: the data and time segments of the last pass, its
    state, the report over all passes, what trimming left out (a dict) or
    None, and the last solve's own report."""
    bar = _progress(progress, max_iter, method)
    callback = None if bar is None else (lambda it, cost: (bar.update(1), bar.set_postfix(cost=f"{cost:.6g}")))
    n_solves = 1 + bool(from_residuals) + (trim is not None)
    last_tol = tol if last_tol is None else last_tol

    def again(data, st, seg_id, tol_):
        return _solve(data, st.prm, st.g, layout, method, full, reference, max_iter, tol_,
                      callback, x=st.x, segments=(seg_id, n_seg), workers=workers)

    trimmed = None
    try:
        st, rep, seg_id = _solve(data, prm, g, layout, method, full, reference, max_iter,
                                 last_tol if n_solves == 1 else tol, callback,
                                 segments=(seg_id, n_seg), workers=workers)
        last = rep
        if from_residuals:
            # re-estimate the noise levels from the residuals, solve again
            a_std, g_std = _residual_std(data, st, layout, rep.accumulation)
            data.accel_std, data.gyro_std = a_std, g_std
            log.info("noise levels from the residuals: accel %.4g m/s², gyro %.4g rad/s (median)",
                     np.median(a_std), np.median(g_std))
            st, last, seg_id = again(data, st, seg_id, last_tol if trim is None else tol)
            rep = _continue_report(replace(rep, cost_history=list(rep.cost_history)), last)
        if trim is not None:
            log.info("%s, first pass: %d iterations, converged=%s (%s)", method, rep.iterations,
                     rep.converged, rep.reason)
            data, st, seg_id, trimmed = trim_accel(data, st, trim, reference, seg_id)
            st, last, seg_id = again(data, st, seg_id, last_tol)
            rep = _continue_report(replace(rep, cost_history=list(rep.cost_history)), last)
    finally:
        if bar is not None:
            bar.close()
    log.info("%s: %d iterations, converged=%s (%s)", method, rep.iterations, rep.converged, rep.reason)
    return data, st, rep, seg_id, trimmed, last


def _continue_report(rep, rep2):
    """``rep`` extended by the report ``rep2`` of a solve that continued it:
    iterations and cost history added up; convergence, its reason and the
    last accumulation those of ``rep2``."""
    rep.iterations += rep2.iterations
    rep.converged = rep2.converged
    rep.reason = rep2.reason
    rep.cost_history += rep2.cost_history
    rep.accumulation = rep2.accumulation
    return rep


def _result(log_, data, st, rep, layout, *, model, method, reference, covariance, seg_id, n_seg,
            seg_length_s, threshold, names, workers, from_residuals, trimmed):
    """Step 6: the :class:`.result.Calibration` at the optimum: the covariance
    (white or sandwich) from the reduced information, the excitation report
    from the same matrix (refusing the calibration if a position is not
    excited), residuals, intrinsics (full model) and what the run did."""
    full = layout.full
    K, G = layout.K, layout.G
    acc = rep.accumulation
    if acc is None or (covariance == "sandwich" and acc.scores is None):
        # the reduced scores per time segment only for the sandwich, at the
        # optimum (they cost about twice the rest of an accumulation)
        sandwich = covariance == "sandwich"
        acc = solvers.accumulate(data, st, layout, full=full,
                                 score_segment=seg_id if sandwich else None,
                                 n_segments=n_seg if sandwich else 0, workers=workers)
    exc = excitation_report(acc.S, layout, threshold=threshold, names=names)
    _refuse_unexcited(exc, threshold)
    cov_white = reduced_covariance(acc.S, layout)
    if covariance == "sandwich":
        cov, note, plain = sandwich_covariance(data, st, layout, acc, cov_white, seg_id, n_seg,
                                               full=full)
        sigma = (f"sandwich: white-noise inverse information corrected for the misfit over "
                 f"{n_seg} time segments of {seg_length_s:.2g} s"
                 + (f" and {data.n_poses} poses" if data.n_poses else "") + f"; {note}")
    else:
        cov = cov_white
        sigma = "white-noise inverse Fisher information (CRB at the estimate)"
    pc = layout.position_columns()
    position_cov = cov[pc[:, :, None], pc[:, None, :]]
    ra, rg = _residual_rms(data, st, acc)
    board = getattr(log_, "board", None)
    nominal = None
    if board is not None and getattr(board, "positions", None) is not None:
        nominal = np.asarray(board.positions, float) - np.asarray(board.positions, float)[reference]
    extra = {}
    if full:
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        a = sd[:K * 15].reshape(K, 15)
        gg = sd[K * 15:].reshape(G, 12)
        extra = dict(accel_gain=st.prm.Ta, accel_gain_std=a[:, 3:12].reshape(K, 3, 3),
                     accel_bias=st.prm.ba, accel_bias_std=a[:, 12:15],
                     gyro_gain=st.prm.Tg, gyro_gain_std=gg[:, 0:9].reshape(G, 3, 3),
                     gyro_bias=st.prm.bg, gyro_bias_std=gg[:, 9:12])
    white_std = np.sqrt(np.maximum(np.diagonal(cov_white)[pc], 0.0))
    if covariance == "sandwich":
        extra_meta = {"uncorrected_sandwich_position_std_m":
                      np.sqrt(np.maximum(np.diagonal(plain)[pc], 0.0)).tolist()}
    else:
        extra_meta = {}
    return Calibration(
        model=model, method=method, reference=reference, positions=st.prm.r,
        position_cov=position_cov, accel_std=data.accel_std, gyro_std=data.gyro_std, sigma=sigma,
        iterations=rep.iterations, converged=rep.converged,
        cost_history=tuple(float(c) for c in rep.cost_history),
        residual_rms_accel=ra, residual_rms_gyro=rg, excitation=exc,
        nominal_positions=nominal, board_name=getattr(board, "name", "custom"),
        n_dynamic=int(data.n), n_poses=int(data.n_poses),
        metadata={"solver": rep.reason, "white_position_std_m": white_std.tolist(),
                  "noise_from": "residuals" if from_residuals else
                  ("given/static poses"), **extra_meta, **(trimmed or {}),
                  "partial_gyro_samples": int((~data.gyro_valid.any(axis=1)
                                               & data.gyro_axes().any(axis=(1, 2))).sum())},
        **extra)


def _collinear(r, tol=1e-6):
    """Whether positions (K, 3) lie on one line (or coincide), within
    ``tol`` m of it."""
    d = r - r.mean(axis=0)
    sv = np.linalg.svd(d, compute_uv=False)
    return sv.size < 2 or sv[1] <= tol * np.sqrt(r.shape[0])


def _refuse_unexcited(exc, threshold):
    if not exc.ok:
        raise CalibrationError(
            f"the motion does not determine {', '.join(exc.weak[:6])}"
            f"{' …' if len(exc.weak) > 6 else ''} (predicted σ above {threshold * 1e3:g} mm): "
            + advice(exc.weak))


def _solve(data, prm, g, layout, method, full, reference, max_iter, tol, callback, x=None,
           segments=(None, 0), workers=None):
    _, x0 = solvers.motion_given_params(data, prm, None if x is None else x[:, 3:6],
                                        workers=workers)
    bad = ~np.all(np.isfinite(x0), axis=1)
    if bad.any() and data.gyro_axis_valid is not None:
        # no fully valid gyroscope (the estimator above takes triads): the
        # valid axes and the accelerometers may still determine the motion
        part = np.flatnonzero(bad & data.gyro_axis_valid.any(axis=(1, 2)))
        if part.size:
            xp, det = motion_from_partial_gyros(data, prm, part)
            x0[part[det]] = xp[det]
            bad[part[det]] = False
            log.info("%d samples without a fully valid gyroscope: motion from their valid "
                     "axes, %d determined", part.size, int(det.sum()))
    seg_id = segments[0]
    if bad.any():
        # a sample the motion estimator cannot determine is left out
        log.info("%d samples leave the motion undetermined; left out", int(bad.sum()))
        data.keep_samples(~bad)
        x0 = x0[~bad]
        seg_id = None if seg_id is None else seg_id[~bad]
    solvers.forget_structured(data)  # masks or noise levels may have changed
    st = solvers.State(prm, x0, g)
    if method == "gauss-newton":
        # no reduced scores per segment in the iterations: only the sandwich
        # needs them, at the optimum (:func:`_result`)
        st, rep = solvers.gauss_newton(data, st, layout, full=full, max_iter=max_iter, tol=tol,
                                       callback=callback, workers=workers)
        return st, rep, seg_id
    scheme = solvers.alternating_full if full else solvers.alternating
    st, rep = scheme(data, st, layout, reference=reference, max_iter=max_iter, tol=tol,
                     callback=callback, workers=workers)
    return st, rep, seg_id


def _residual_rms(data, st, acc=None):
    """RMS residual per accelerometer (K,) and gyroscope triad (G,), from
    the whitened cost per triad of an accumulation at ``st`` if it has one."""
    na = np.maximum(data.accel_axes().sum(axis=(0, 2)) / 3, 1)  # triad readings (axes / 3)
    ng = np.maximum(data.gyro_axes().sum(axis=(0, 2)) / 3, 1)
    weighted = data.accel_weight is not None or data.gyro_weight is not None
    if getattr(acc, "triad_cost", None) is not None and not weighted:
        ca, cg = acc.triad_cost
        return (np.sqrt(ca * data.accel_std ** 2 / (3 * na)),
                np.sqrt(cg * data.gyro_std ** 2 / (3 * ng)))
    ea, eg, _ = solvers.dynamic_residuals(st.prm, st.x, data, slice(None))
    ea = ea * data.accel_std[None, :, None]
    eg = eg * data.gyro_std[None, :, None]
    if data.accel_weight is not None:  # the readings' residuals, unweighted
        ea = ea / np.sqrt(data.accel_weight)[:, None, None]
    if data.gyro_weight is not None:
        eg = eg / np.sqrt(data.gyro_weight)[:, None, None]
    return (np.sqrt((ea ** 2).sum(axis=(0, 2)) / (3 * na)),
            np.sqrt((eg ** 2).sum(axis=(0, 2)) / (3 * ng)))


def _residual_std(data, st, layout, acc=None):
    """Noise levels from the residuals, corrected for the degrees of freedom
    the fit used (9 per sample and the sensor parameters); ``acc``: an
    accumulation at ``st``, if at hand."""
    ra, rg = _residual_rms(data, st, acc)
    n_obs = data.accel_axes().sum() + data.gyro_axes().sum()
    dof = n_obs - 9 * data.n - layout.free_index.size
    factor = np.sqrt(n_obs / max(dof, 1))
    return np.maximum(ra * factor, 1e-12), np.maximum(rg * factor, 1e-12)


def _progress(progress, total, method):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=f"calibrate ({method})", unit="it", leave=False)
