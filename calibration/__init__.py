"""imuarray.calibration — batch calibrators, the Cramér–Rao bound,
calibration results, Monte Carlo studies and fleet runs."""

from imuarray.calibration.calibrate import calibrate
from imuarray.calibration.fuse import fuse
from imuarray.calibration.crb import excitation_report, position_crb, position_information
from imuarray.calibration.timed_crb import simulated_timed_crb, timed_position_crb
from imuarray.calibration.result import Calibration, CalibrationError, Excitation, SchemaError
from imuarray.calibration.executors import SerialExecutor
from imuarray.calibration.fleet import BoardResult, calibrate_many
from imuarray.calibration.montecarlo import AccuracyTrial, TrialResult, monte_carlo
from imuarray.calibration.timing import TimingEstimate

__all__ = ["calibrate", "Calibration", "CalibrationError", "Excitation", "SchemaError",
           "position_crb", "position_information", "timed_position_crb", "simulated_timed_crb", "excitation_report", "monte_carlo",
           "calibrate_many", "BoardResult", "AccuracyTrial", "TrialResult", "SerialExecutor",
           "fuse", "TimingEstimate"]
