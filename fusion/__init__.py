"""imuarray.fusion — the shared measurement model, the per-sample ML motion
estimator and the streaming filter. Imports nothing of ``datasets`` or
``calibration``."""

from imuarray.fusion.model import ArrayModel, accel_physical, skew

__all__ = ["ArrayModel", "accel_physical", "skew"]
