"""imuarray.fusion — the shared measurement model, the per-sample ML motion
estimator and the streaming filter. Imports nothing of ``datasets`` or
``calibration``, and neither matplotlib nor control at import time."""

from importlib.metadata import PackageNotFoundError, version as _version

from imuarray.fusion.ekf import (ArrayEKF, FilterResult, ObservabilityReport, UpdateResult,
                                 motion_state_space, observability)
from imuarray.fusion.errors import FilterDivergence, FormatError, ImuArrayError
from imuarray.fusion.model import ArrayModel, accel_physical, skew
from imuarray.fusion.motion import Motion, estimate_motion, motion_information

try:
    __version__ = _version("imuarray")
except PackageNotFoundError:  # pragma: no cover - running from a bare tree
    __version__ = "0+unknown"

__all__ = [
    "ArrayModel", "accel_physical", "skew", "Motion", "estimate_motion",
    "motion_information", "ImuArrayError", "FilterDivergence", "FormatError", "ArrayEKF",
    "FilterResult", "ObservabilityReport", "UpdateResult", "motion_state_space", "observability",
]
