"""Files of the streaming filter's estimates over time: CSV (one row per kept
estimate) and MCAP (one JSON message per kept estimate on
``/imuarray/filter``), both in SI units.

Both writers take the :class:`~imuarray.fusion.FilterResult` that
:meth:`imuarray.fusion.ArrayEKF.run` returns and read only its attributes
``time``, ``specific_force``, ``omega``, ``domega``, ``positions``,
``position_std``, ``nis`` and ``dof``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

__all__ = ["write_estimates_csv", "write_estimates_mcap", "estimate_columns",
           "ESTIMATE_SCHEMA_NAME", "ESTIMATE_TOPIC"]

ESTIMATE_SCHEMA_NAME = "imuarray.FilterEstimate"
ESTIMATE_TOPIC = "/imuarray/filter"


def estimate_columns(n_accel):
    """The column names of :func:`write_estimates_csv`, units in the names.

    Parameters
    ----------
    n_accel : int
        Accelerometer triads K of the filtered board.

    Returns
    -------
    list of str
        ``time_s``; specific force ``s`` (m/s²), angular velocity ``w``
        (rad/s) and acceleration ``dw`` (rad/s²); the positions ``rK`` and
        their σ (m); ``nis`` and ``dof``: 1 + 9 + 6 K + 2 columns.

    Examples
    --------
    >>> cols = estimate_columns(2)
    >>> cols[:4], cols[10:13], cols[-2:], len(cols)
    (['time_s', 's_x_mps2', 's_y_mps2', 's_z_mps2'], ['r0_x_m', 'r0_y_m', 'r0_z_m'], ['nis', 'dof'], 24)
    """
    cols = ["time_s"]
    cols += [f"{q}_{c}_{u}" for q, u in (("s", "mps2"), ("w", "radps"), ("dw", "radps2"))
             for c in "xyz"]
    cols += [f"r{k}_{c}_m" for k in range(n_accel) for c in "xyz"]
    cols += [f"r{k}_{c}_std_m" for k in range(n_accel) for c in "xyz"]
    return cols + ["nis", "dof"]


def _table(result):
    n, K = result.positions.shape[:2]
    return np.column_stack([result.time, result.specific_force, result.omega, result.domega,
                            result.positions.reshape(n, 3 * K),
                            result.position_std.reshape(n, 3 * K), result.nis, result.dof])


def write_estimates_csv(result, path):
    """Write the filter's estimates as CSV, one row per kept estimate.

    Parameters
    ----------
    result : FilterResult
        ``positions`` and ``position_std`` of shape (n, K, 3), m;
        ``specific_force`` (n, 3) m/s², ``omega`` (n, 3) rad/s,
        ``domega`` (n, 3) rad/s², ``time``, ``nis``, ``dof`` (n,).
    path : str or os.PathLike
        Overwritten if it exists.

    Returns
    -------
    pathlib.Path

    Notes
    -----
    A header row of :func:`estimate_columns`, then the values with 10
    significant digits.
    """
    path = Path(os.fspath(path))
    K = result.positions.shape[1]
    np.savetxt(path, _table(result), delimiter=",", header=",".join(estimate_columns(K)),
               comments="", fmt="%.10g")
    return path


def write_estimates_mcap(result, path, *, source=""):
    """Write the filter's estimates as MCAP, one JSON message per kept estimate.

    Parameters
    ----------
    result : FilterResult
        As for :func:`write_estimates_csv`.
    path : str or os.PathLike
        Overwritten if it exists.
    source : str, keyword-only
        Name of the filtered recording, stored in the channel's metadata.

    Returns
    -------
    pathlib.Path

    Notes
    -----
    Channel ``/imuarray/filter``, message encoding ``json``, a
    ``jsonschema`` schema ``imuarray.FilterEstimate`` with the unit of every
    field (SI). Log times are ns from the recording's clock (shifted to
    start at 0 if the first estimate is earlier).
    """
    from mcap.writer import Writer

    schema = {"type": "object", "title": ESTIMATE_SCHEMA_NAME, "properties": {
        "time": {"type": "number", "description": "s"},
        "specific_force": {"type": "array", "description": "m/s², board frame"},
        "omega": {"type": "array", "description": "rad/s"},
        "domega": {"type": "array", "description": "rad/s²"},
        "positions": {"type": "array", "description": "(K, 3) m, relative to the reference"},
        "position_std": {"type": "array", "description": "(K, 3) m"},
        "nis": {"type": "number"}, "dof": {"type": "integer"}}}
    path = Path(os.fspath(path))
    t0 = min(0.0, float(result.time[0])) if result.time.size else 0.0
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="imuarray")
        sid = w.register_schema(name=ESTIMATE_SCHEMA_NAME, encoding="jsonschema",
                                data=json.dumps(schema).encode())
        ch = w.register_channel(topic=ESTIMATE_TOPIC, message_encoding="json", schema_id=sid,
                                metadata={"source": str(source)})
        for i in range(result.time.size):
            msg = {"time": float(result.time[i]),
                   "specific_force": result.specific_force[i].tolist(),
                   "omega": result.omega[i].tolist(), "domega": result.domega[i].tolist(),
                   "positions": result.positions[i].tolist(),
                   "position_std": result.position_std[i].tolist(),
                   "nis": float(result.nis[i]), "dof": int(result.dof[i])}
            ns = int(round((result.time[i] - t0) * 1e9))
            w.add_message(channel_id=ch, log_time=ns, publish_time=ns, sequence=i,
                          data=json.dumps(msg).encode())
        w.finish()
    return path
