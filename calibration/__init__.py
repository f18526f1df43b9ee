"""imuarray.calibration — batch calibrators, the Cramér–Rao bound,
calibration results and the command-line interface."""
