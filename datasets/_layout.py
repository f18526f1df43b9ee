"""Internal helpers on a board's layout shared by the file formats."""

from __future__ import annotations

import numpy as np

__all__ = ["gyro_of_imu"]


def gyro_of_imu(board, why):
    """Index of the gyroscope of each IMU (-1: none), for formats that carry
    at most one per IMU; ``why`` ends the error for an IMU with two.

    Examples
    --------
    >>> from imuarray.datasets import Board
    >>> gyro_of_imu(Board.from_positions([[0.0, 0, 0], [0.01, 0, 0]]), "").tolist()
    [0, 1]
    """
    g_of = np.full(board.n_accel, -1)
    for g, k in enumerate(board.gyro_imu):
        if g_of[k] >= 0:
            raise ValueError(f"IMU {k} has more than one gyroscope; {why}")
        g_of[k] = g
    return g_of
