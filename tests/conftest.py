"""Shared fixtures. Every random test draws from an explicitly seeded
``np.random.default_rng``; nothing uses the global numpy seed."""

from pathlib import Path
import os

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def mimu4444_positions():
    """The 32 nominal accelerometer positions of the MIMU4444 board (m),
    written out from the numbering in ../shared/data/mimu4444/README.md,
    independently of imuarray.datasets so that the fusion tests stand alone."""
    i = np.arange(32)
    dx = dy = 6.3e-3
    return np.stack([(i // 8 - 1.5) * dx,
                     np.array([0.5, 1.5, -1.5, -0.5])[(i // 2) % 4] * dy,
                     np.where(i % 2 == 0, 1e-3, -1e-3)], axis=1)


@pytest.fixture
def positions32():
    return mimu4444_positions()


@pytest.fixture
def positions8():
    return mimu4444_positions()[[2, 3, 4, 5, 26, 27, 28, 29]]


def random_motion(rng, n, rate):
    """n samples of motion with |ω| = rate (rad/s) in random directions,
    angular acceleration ~100 rad/s², specific force ~10 m/s²."""
    w = rng.normal(size=(n, 3))
    w *= rate / np.linalg.norm(w, axis=1, keepdims=True)
    dw = 100.0 * rng.normal(size=(n, 3))
    s = 10.0 * rng.normal(size=(n, 3))
    return s, w, dw


def mimu4444_data_dir():
    """The real recordings, or None where they are absent."""
    env = os.environ.get("IMUARRAY_MIMU4444")
    path = Path(env) if env else REPO.parent / "shared" / "data" / "mimu4444"
    return path if (path / "exp_1" / "data.bin").exists() else None
