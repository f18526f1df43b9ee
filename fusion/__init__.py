"""imuarray.fusion — the shared measurement model, the per-sample ML motion
estimator, the streaming filter and the online self-calibrating filter. Imports nothing of ``datasets`` or
``calibration``, and neither matplotlib nor control at import time."""

from imuarray import __version__  # noqa: F401 - kept importable from here
from imuarray.fusion.ekf import ArrayEKF
from imuarray.fusion.ekf_observability import ObservabilityReport, observability
from imuarray.fusion.process import motion_state_space
from imuarray.fusion.results import FilterResult, UpdateResult
from imuarray.errors import FilterDivergence, FormatError, ImuArrayError
from imuarray.fusion.model import GRAVITY, ArrayModel, accel_physical, skew
from imuarray.fusion.motion import Motion, estimate_motion, motion_information
from imuarray.fusion.online import OnlineCalibrator
from imuarray.fusion.online_results import OnlineResult, OnlineUpdate

__all__ = [
    "GRAVITY", "ArrayModel", "accel_physical", "skew", "Motion", "estimate_motion",
    "motion_information", "ImuArrayError", "FilterDivergence", "FormatError", "ArrayEKF",
    "FilterResult", "ObservabilityReport", "UpdateResult", "motion_state_space", "observability",
    "OnlineCalibrator", "OnlineResult", "OnlineUpdate",
]
