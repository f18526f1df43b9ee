"""Exceptions of imuarray. Every error the library raises on purpose derives
from :class:`ImuArrayError`, so that the command line can turn it into a
one-line reason and an exit code instead of a traceback. All are importable
from the package root (``from imuarray import FormatError``)."""


class ImuArrayError(Exception):
    """Base class of imuarray's own errors."""


class FilterDivergence(ImuArrayError, RuntimeError):
    """The streaming filter's state stopped being trustworthy (non-finite or
    a covariance that lost positive definiteness)."""


class FormatError(ImuArrayError, ValueError):
    """A file is not of the format it should be (not MCAP, foreign schema,
    unreadable frames)."""


class SchemaError(ImuArrayError, ValueError):
    """A calibration file that this imuarray cannot read: written by a newer
    schema version, not YAML/JSON, or with missing or ill-typed fields. The
    message names the field (or version) and what to do."""


class CalibrationError(ImuArrayError, ValueError):
    """A calibration that cannot be trusted, raised by ``calibrate`` instead
    of returning numbers (e.g. motion that leaves positions unidentifiable);
    the message names the problem and what to do."""
