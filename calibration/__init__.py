"""imuarray.calibration — batch calibrators, the Cramér–Rao bound,
calibration results and the command-line interface."""

from imuarray.calibration.calibrate import calibrate
from imuarray.calibration.crb import excitation_report, position_crb, position_information
from imuarray.calibration.result import Calibration, CalibrationError, Excitation, SchemaError

__all__ = ["calibrate", "Calibration", "CalibrationError", "Excitation", "SchemaError",
           "position_crb", "position_information", "excitation_report"]
