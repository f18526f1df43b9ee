"""imuarray — self-calibration and sensor fusion of inertial sensor arrays.

The package root holds the version and the exception types; the work is in
the subpackages:

- :mod:`imuarray.fusion` — the shared measurement model, the per-sample
  maximum-likelihood motion estimator and the streaming filter;
- :mod:`imuarray.datasets` — boards, array logs, the simulator and every file
  format;
- :mod:`imuarray.calibration` — batch calibrators, the Cramér–Rao bound and
  calibration results;
- :mod:`imuarray.cli` — the ``imuarray`` command line;
- :mod:`imuarray.plots` — figures (the ``plots`` extra: matplotlib).

>>> import imuarray
>>> issubclass(imuarray.FormatError, imuarray.ImuArrayError)
True
"""

from importlib.metadata import PackageNotFoundError, version as _version

from imuarray.errors import (CalibrationError, FilterDivergence, FormatError, ImuArrayError,
                             SchemaError)

try:
    __version__ = _version("imuarray")
except PackageNotFoundError:  # pragma: no cover - running from a bare tree
    __version__ = "0+unknown"

__all__ = ["__version__", "ImuArrayError", "FilterDivergence", "FormatError", "SchemaError",
           "CalibrationError"]
