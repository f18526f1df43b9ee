"""What a board description file says about one IMU beyond its geometry:
its name, its ROS topic, its noise densities and its ranges.

The geometry (position, axes, which gyroscope belongs to it) lives in the
:class:`~imuarray.datasets.Board` arrays; an :class:`ImuSpec` per IMU rides
along in ``Board.imus``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

__all__ = ["ImuSpec", "SPEC_UNITS"]

#: Unit of every numeric field of :class:`ImuSpec` (SI; continuous-time
#: noise densities and random walks as Kalibr's ``imu.yaml`` states them).
SPEC_UNITS = {
    "accel_noise_density": "m/s^2/sqrt(Hz)",
    "accel_random_walk": "m/s^3/sqrt(Hz)",
    "gyro_noise_density": "rad/s/sqrt(Hz)",
    "gyro_random_walk": "rad/s^2/sqrt(Hz)",
    "accel_range": "m/s^2",
    "gyro_range": "rad/s",
    "update_rate": "Hz",
}


@dataclass(frozen=True)
class ImuSpec:
    """Name, topic and optional data-sheet figures of one IMU of a board.

    Attributes
    ----------
    name : str
        Unique within the board, e.g. ``"imu00"`` or a PCB designator.
    rostopic : str or None
        The ROS topic its ``sensor_msgs/msg/Imu`` messages arrive on.
    accel_noise_density : float or None — m/s²/√Hz (white noise)
    accel_random_walk : float or None — m/s³/√Hz (bias instability)
    gyro_noise_density : float or None — rad/s/√Hz
    gyro_random_walk : float or None — rad/s²/√Hz
    accel_range : float or None — full scale ±, m/s²
    gyro_range : float or None — full scale ±, rad/s
    update_rate : float or None — Hz

    Examples
    --------
    >>> spec = ImuSpec("imu0", rostopic="/imu0/data", gyro_range=34.9)
    >>> spec.name, spec.accel_range
    ('imu0', None)
    >>> ImuSpec("imu0", accel_range=-1.0)
    Traceback (most recent call last):
    ...
    ValueError: accel_range must be a positive finite number (m/s^2); got -1.0
    """

    name: str
    rostopic: str | None = None
    accel_noise_density: float | None = None
    accel_random_walk: float | None = None
    gyro_noise_density: float | None = None
    gyro_random_walk: float | None = None
    accel_range: float | None = None
    gyro_range: float | None = None
    update_rate: float | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name must be a non-empty string; got {self.name!r}")
        if self.rostopic is not None and (not isinstance(self.rostopic, str)
                                          or not self.rostopic):
            raise ValueError(f"rostopic must be a non-empty string or None; "
                             f"got {self.rostopic!r}")
        for field in SPEC_UNITS:
            v = getattr(self, field)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) \
                    or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{field} must be a positive finite number "
                                 f"({SPEC_UNITS[field]}); got {v!r}")
            object.__setattr__(self, field, float(v))

    def to_dict(self):
        """The fields that are set, as plain values."""
        return {f.name: getattr(self, f.name) for f in fields(self)
                if getattr(self, f.name) is not None}

    @classmethod
    def from_dict(cls, d):
        """Inverse of :meth:`to_dict`."""
        return cls(**d)
