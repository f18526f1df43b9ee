"""Exceptions of imuarray. Every error the library raises on purpose derives
from :class:`ImuArrayError`, so that the CLI can turn it into a one-line
reason and an exit code instead of a traceback."""


class ImuArrayError(Exception):
    """Base class of imuarray's own errors."""


class FilterDivergence(ImuArrayError, RuntimeError):
    """The streaming filter's state stopped being trustworthy (non-finite or
    a covariance that lost positive definiteness)."""


class FormatError(ImuArrayError, ValueError):
    """A file is not of the format it should be (not MCAP, foreign schema,
    unreadable frames)."""
