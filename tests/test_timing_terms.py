"""What limits the first-order read-out timing model on the simulator, and
the study of the terms beyond it (``benchmarks/study_timing_terms.py`` and
its model ``benchmarks/timing_terms.py``,
``benchmarks/RESULTS_timing.md``, "Beyond the first-order model").

- The study's own timed model (used to try the terms the library leaves
  out) has Jacobians that match central differences, and its first-order
  part equals the library's timed residuals: the study keeps measuring what
  it says while the library's solver changes inside.
- On the hand-held preset the shocks raise the first-order model's
  position error: the same seeded record without shocks calibrates
  better.
"""

from __future__ import annotations

import dataclasses
import importlib.util

import numpy as np
from conftest import REPO

from imuarray.calibration import calibrate
from imuarray.calibration.solvers import truth_in_gauge
from imuarray.datasets import mimu4444
from imuarray.datasets.simulator import Regime


def _study():
    spec = importlib.util.spec_from_file_location(
        "timing_terms", REPO / "benchmarks" / "timing_terms.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_study_model_matches_finite_differences_and_library():
    c = _study().check()
    assert c["jacobian_rel_error"] < 1e-6
    assert c["first_order_vs_library_rel"] < 1e-10


def _error_um(cal, truth):
    g = truth_in_gauge(truth.positions, truth.accel_gain, truth.accel_bias, truth.gyro_gain,
                       truth.gyro_bias)
    d = (cal.positions - cal.positions[0]) - (g.r - g.r[0])
    return float(np.sqrt(np.mean(d[1:] ** 2)) * 1e6)


#: Simulated seconds: long enough for the timing to be identified (it is on
#: in both records), short enough for CI.
DURATION = 10.0

#: The error with shocks must exceed the error without them by this factor.
#: Measured at 10 s with the preset's shocks matched to the real runs
#: (benchmarks/RESULTS_timing_bias.md), seeds 1–5: 85 / 22, 77 / 27, 69 / 33,
#: 107 / 66, 56 / 25 µm, ratios 1.6–3.8. A simulator that ignored the shock
#: rate (the same record twice) gives 1.
RATIO = 1.5


def test_shocks_are_what_limits_the_first_order_model():
    """Seeded 10 s of the hand-held preset (read-out timing on), the
    default calibration without the misfit weights (the first-order model
    alone), with and without the shocks: without them the position error
    against the truth is smaller. (The default's weights take part of the
    shocks' error away: 76 against 85 µm at seed 1, 40–76 against 56–107 µm
    over seeds 1–5.)"""
    base = Regime.preset("mimu4444-handheld")
    calm = dataclasses.replace(base, handheld=dataclasses.replace(base.handheld, shock_rate=0.0))
    board = mimu4444(corners=True)
    err = {}
    for name, regime in (("shocks", base), ("calm", calm)):
        log_ = regime.simulate(board, duration=DURATION, seed=1)
        cal = calibrate(log_, model="full", progress=False, weights="off")
        assert cal.timing is not None, f"{name}: the read-out timing was not turned on"
        err[name] = _error_um(cal, log_.truth)
    assert err["calm"] * RATIO < err["shocks"], err
