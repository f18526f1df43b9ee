"""The calibration file: its schema, how a :class:`.result.Calibration` is
written to it and read back.

File format (schema version :data:`SCHEMA_VERSION`)
---------------------------------------------------
YAML (``.yaml``/``.yml``) or JSON (``.json``), chosen by the extension, with
the same content::

    schema_version: 2            # refuse to read a newer one; 1 still reads
    library_version: 0.1.0       # the imuarray that wrote it
    frame: board                 # every vector is in the board frame
    reference: 0                 # the IMU at the origin of the positions
    board_name, model, method, sigma, iterations, converged, cost_history,
    n_dynamic, n_poses
    units: {imus: {field: unit}, gyros: {field: unit}, excitation: {...}}
    excitation: {threshold, ok, weak}
    imus:                        # one entry per IMU (accelerometer triad k)
      - {imu: k, position, position_std, position_cov, nominal_position,
         predicted_std, noise_std, residual_rms, gain, gain_std, bias, bias_std,
         axis_offsets, axis_offset_std}    # the last two optional, see below
    gyros:                       # one entry per gyroscope triad g
      - {gyro: g, noise_std, residual_rms, gain, gain_std, bias, bias_std}
    timing:                      # schema 2; null without read-out timing
      {period, phase, phase_std, beat, beat_std, lag, lag_std, remainder_std,
       remainder_rms, explained}
    metadata: {...}

Version-1 files (no ``timing`` field, no ``units.timing``) load with
``timing = None``.

``axis_offsets`` and ``axis_offset_std`` (3 × 3 each, m, rows = board axes
x, y, z: where each axis of the IMU's accelerometer senses, from its
position) are written only for a calibration that used per-axis sensing
points, in every IMU entry, with their units in ``units.imus``; without them
the file has neither key (so every file of schema 2 without them reads as
before), and a file that lacks them loads with both None.

Floats are written with ``repr`` precision, so :meth:`Calibration.load`
returns every array bit for bit. ``position_std`` is written for the reader
and recomputed from ``position_cov`` on loading. The loader checks the units
block against the units above and does not convert: a file in other units is
refused with a :class:`SchemaError`.
"""

from __future__ import annotations

import json

import numpy as np
import yaml

from imuarray import __version__
from imuarray._plain import plain
from imuarray.calibration.timing import TimingEstimate
from imuarray.errors import SchemaError

__all__ = ["SCHEMA_VERSION", "UNITS", "to_dict", "dump", "format_of", "parse",
           "fields_from_dict"]

#: Version of the calibration file schema this imuarray writes and reads.
SCHEMA_VERSION = 2

YAML_SUFFIXES = (".yaml", ".yml")
JSON_SUFFIXES = (".json",)

#: Units of every entry field of the file (checked on loading, never converted).
UNITS = {
    "imus": {"position": "m", "position_std": "m", "position_cov": "m^2",
             "nominal_position": "m", "predicted_std": "m", "noise_std": "m/s^2",
             "residual_rms": "m/s^2", "gain": "1", "gain_std": "1",
             "bias": "m/s^2", "bias_std": "m/s^2"},
    "gyros": {"noise_std": "rad/s", "residual_rms": "rad/s", "gain": "1",
              "gain_std": "1", "bias": "rad/s", "bias_std": "rad/s"},
    "excitation": {"threshold": "m"},
    "timing": {"period": "s", "phase": "cycles", "phase_std": "cycles", "beat": "Hz",
               "beat_std": "Hz", "lag": "s", "lag_std": "s", "remainder_std": "s",
               "remainder_rms": "s", "explained": "1"},
}

#: Per-IMU entry fields written only when the calibration has them, in every
#: entry, with their units (absent otherwise): (Calibration field, entry
#: field, shape per entry, unit).
IMU_WHEN_GIVEN = (
    ("axis_offsets", "axis_offsets", (3, 3), "m"),
    ("axis_offset_std", "axis_offset_std", (3, 3), "m"),
)

#: Unit groups that a file of schema 1 does not have.
NEW_IN_2 = ("timing",)

#: (name of the Calibration field, name of the entry field, shape per entry)
IMU_ARRAYS = (
    ("positions", "position", (3,)),
    ("position_cov", "position_cov", (3, 3)),
    ("accel_std", "noise_std", ()),
    ("residual_rms_accel", "residual_rms", ()),
)
IMU_OPTIONAL = (
    ("nominal_positions", "nominal_position", (3,)),
    ("accel_gain", "gain", (3, 3)),
    ("accel_gain_std", "gain_std", (3, 3)),
    ("accel_bias", "bias", (3,)),
    ("accel_bias_std", "bias_std", (3,)),
)
GYRO_ARRAYS = (
    ("gyro_std", "noise_std", ()),
    ("residual_rms_gyro", "residual_rms", ()),
)
GYRO_OPTIONAL = (
    ("gyro_gain", "gain", (3, 3)),
    ("gyro_gain_std", "gain_std", (3, 3)),
    ("gyro_bias", "bias", (3,)),
    ("gyro_bias_std", "bias_std", (3,)),
)
TOP_FIELDS = ("schema_version", "frame", "reference", "board_name", "model", "method",
               "sigma", "iterations", "converged", "cost_history", "n_dynamic", "n_poses",
               "units", "excitation", "imus", "gyros", "metadata")


def to_dict(cal):
    """The file content of a :class:`.result.Calibration` as plain Python (what
    :meth:`~.result.Calibration.save` writes); floats are Python floats."""
    def entries(count, index_key, required, optional, extra):
        out = []
        for i in range(count):
            e = {index_key: i}
            for attr, key, _ in required:
                e[key] = getattr(cal, attr)[i].tolist()
            e.update(extra(i))
            for attr, key, _ in optional:
                a = getattr(cal, attr)
                e[key] = None if a is None else a[i].tolist()
            out.append(e)
        return out

    std = cal.position_std
    pred = cal.excitation.predicted_std
    imus = entries(cal.n_accel, "imu", IMU_ARRAYS, IMU_OPTIONAL,
                   lambda k: {"position_std": std[k].tolist(),
                              "predicted_std": pred[k].tolist()})
    order = ("imu", "position", "position_std", "position_cov", "nominal_position",
             "predicted_std", "noise_std", "residual_rms")
    imus = [{**{key: e[key] for key in order}, **e} for e in imus]  # readable order
    units = {k: dict(v) for k, v in UNITS.items()}
    for attr, key, _, unit in IMU_WHEN_GIVEN:
        a = getattr(cal, attr)
        if a is not None:
            for k, e in enumerate(imus):
                e[key] = a[k].tolist()
            units["imus"][key] = unit
    gyros = entries(cal.n_gyro, "gyro", GYRO_ARRAYS, GYRO_OPTIONAL, lambda g: {})
    ex = cal.excitation
    return {
        "schema_version": SCHEMA_VERSION,
        "library_version": __version__,
        "frame": "board",
        "reference": cal.reference,
        "board_name": cal.board_name,
        "model": cal.model,
        "method": cal.method,
        "sigma": cal.sigma,
        "iterations": cal.iterations,
        "converged": cal.converged,
        "cost_history": list(cal.cost_history),
        "n_dynamic": cal.n_dynamic,
        "n_poses": cal.n_poses,
        "units": units,
        "excitation": {"threshold": ex.threshold, "ok": ex.ok, "weak": list(ex.weak)},
        "imus": imus,
        "gyros": gyros,
        "timing": None if cal.timing is None else cal.timing.to_dict(),
        "metadata": plain(cal.metadata, "metadata"),  # a copy
    }


def format_of(path):
    """``"yaml"`` or ``"json"`` from the extension of ``path`` (a Path)."""
    suffix = path.suffix.lower()
    if suffix in YAML_SUFFIXES:
        return "yaml"
    if suffix in JSON_SUFFIXES:
        return "json"
    raise ValueError(f"cannot tell the format of {str(path)!r} from its extension "
                     f"{suffix or '(none)'!r}; use .yaml, .yml or .json")


class _Dumper(getattr(yaml, "CSafeDumper", yaml.SafeDumper)):
    """Safe YAML with inline lists of numbers and no line wrapping."""


def dump(d, fmt, reference):
    """The text of the file: ``d`` (:func:`to_dict`) as JSON, or as YAML after
    a comment header naming the units and the ``reference`` triad."""
    if fmt == "json":
        return json.dumps(d, indent=1, ensure_ascii=False) + "\n"
    header = (f"# imuarray calibration, schema {SCHEMA_VERSION}. Positions in metres, board "
              f"frame, relative to the\n# reference triad (0-based index {reference}). Units "
              f"of every field in 'units'.\n# Read with "
              f"imuarray.calibration.Calibration.load.\n")
    body = yaml.dump(d, Dumper=_Dumper, sort_keys=False, default_flow_style=None,
                     allow_unicode=True, width=1 << 30)
    return header + body


def parse(path, raw):
    """The mapping in the bytes ``raw`` of the file ``path``: JSON if ``path``
    ends in ``.json``, otherwise YAML.

    Raises
    ------
    SchemaError
        Not UTF-8 text, or not valid JSON / YAML.
    """
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise SchemaError(f"{path} is not a calibration file (not UTF-8 text); pass a "
                          f"YAML or JSON file written by Calibration.save") from None
    try:
        if path.suffix.lower() in JSON_SUFFIXES:
            d = json.loads(text)
        else:
            d = yaml.safe_load(text)
    except (ValueError, yaml.YAMLError) as exc:
        kind = "JSON" if path.suffix.lower() in JSON_SUFFIXES else "YAML"
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SchemaError(f"{path} is not valid {kind} ({first}); pass a file written by "
                          f"Calibration.save") from None
    return d


def fields_from_dict(d, source):
    """The arguments of :class:`.result.Calibration` from a file's mapping
    ``d``, checked against the schema; ``excitation`` as the tuple
    ``(predicted_std, weak, threshold, ok)`` of :class:`.result.Excitation`.
    ``source`` names the file in the error messages.

    Raises
    ------
    SchemaError
        Naming the missing or ill-typed field, or the schema version.
    """
    def fail(msg):
        raise SchemaError(f"{source}: {msg}")

    if not isinstance(d, dict):
        fail(f"not a calibration file (top level is {type(d).__name__}, not a mapping); pass "
             f"a file written by Calibration.save")
    if "schema_version" not in d:
        fail("missing field 'schema_version'; not a file written by Calibration.save")
    version = d["schema_version"]
    if isinstance(version, bool) or not isinstance(version, int):
        fail(f"field 'schema_version' must be an integer; got {version!r}")
    if version > SCHEMA_VERSION:
        fail(f"written by a newer imuarray (schema {version} > {SCHEMA_VERSION}, library "
             f"{d.get('library_version', 'unknown')}); upgrade imuarray to read it")
    if version < 1:
        fail(f"field 'schema_version' = {version} is not a schema this imuarray knows "
             f"(1..{SCHEMA_VERSION})")
    missing = [f for f in TOP_FIELDS if f not in d]
    if missing:
        fail(f"missing field(s) {', '.join(map(repr, missing))}; re-create the file with "
             f"Calibration.save")
    if d["frame"] != "board":
        fail(f"field 'frame' = {d['frame']!r}; this imuarray reads board-frame files only")
    units = d["units"]
    for group, expected in UNITS.items():
        if version < 2 and group in NEW_IN_2:
            continue
        got = units.get(group) if isinstance(units, dict) else None
        for key, unit in expected.items():
            have = got.get(key) if isinstance(got, dict) else None
            if have != unit:
                fail(f"field 'units.{group}.{key}' is {have!r}, expected {unit!r}; "
                     f"convert the file to SI units")

    def typed(name, kinds, what):
        v = d[name]
        if isinstance(v, bool) and bool not in kinds or not isinstance(v, kinds):
            fail(f"field {name!r} must be {what}; got {v!r}")
        return v

    kw = {}
    for name in ("board_name", "model", "method", "sigma"):
        kw[name] = typed(name, (str,), "a string")
    for name in ("reference", "iterations", "n_dynamic", "n_poses"):
        kw[name] = typed(name, (int,), "an integer")
    kw["converged"] = typed("converged", (bool,), "true or false")
    kw["metadata"] = typed("metadata", (dict,), "a mapping")
    costs = typed("cost_history", (list,), "a list of numbers")
    if not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in costs):
        fail("field 'cost_history' must be a list of numbers")
    kw["cost_history"] = tuple(float(c) for c in costs)

    def array(value, name, shape):
        try:
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            fail(f"field {name!r} must be numbers of shape {shape}; got {value!r}")
        if a.shape != shape or isinstance(value, bool):
            fail(f"field {name!r} must be numbers of shape {shape}; got {value!r}")
        return a

    def stack(group, index_key, required, optional):
        items = d[group]
        if not isinstance(items, list) or not items and group == "imus":
            fail(f"field {group!r} must be a non-empty list of entries")
        for i, e in enumerate(items):
            if not isinstance(e, dict):
                fail(f"field '{group}[{i}]' must be a mapping; got {e!r}")
            keys = [index_key] + [key for _, key, _ in required + optional]
            gone = [k for k in keys if k not in e]
            if gone:
                fail(f"missing field(s) {', '.join(f'{group}[{i}].{k}' for k in gone)}; "
                     f"re-create the file with Calibration.save")
            if e[index_key] != i or isinstance(e[index_key], bool):
                fail(f"field '{group}[{i}].{index_key}' = {e[index_key]!r}; entries must be "
                     f"numbered 0, 1, 2, ... in order")
        out = {}
        for attr, key, shape in required:
            out[attr] = np.array([array(e[key], f"{group}[{i}].{key}", shape)
                                  for i, e in enumerate(items)]).reshape((len(items),) + shape)
        for attr, key, shape in optional:
            present = [e[key] is not None for e in items]
            if not any(present):
                out[attr] = None
            elif not all(present):
                fail(f"field '{group}[{present.index(False)}].{key}' is null but "
                     f"'{group}[{present.index(True)}].{key}' is not; give it for every "
                     f"entry or for none")
            else:
                out[attr] = np.array([array(e[key], f"{group}[{i}].{key}", shape)
                                      for i, e in enumerate(items)])
        return out

    imus = stack("imus", "imu", list(IMU_ARRAYS), list(IMU_OPTIONAL))
    for i, e in enumerate(d["imus"]):
        if "predicted_std" not in e:
            fail(f"missing field(s) imus[{i}].predicted_std; re-create the file with "
                 f"Calibration.save")
    predicted = np.array([array(e["predicted_std"], f"imus[{i}].predicted_std", (3,))
                          for i, e in enumerate(d["imus"])])
    for attr, key, shape, unit in IMU_WHEN_GIVEN:
        present = [e.get(key) is not None for e in d["imus"]]
        imus[attr] = None
        if not any(present):
            continue
        if not all(present):
            fail(f"field 'imus[{present.index(False)}].{key}' is missing or null but "
                 f"'imus[{present.index(True)}].{key}' is not; give it for every entry or for "
                 f"none")
        have = units["imus"].get(key) if isinstance(units.get("imus"), dict) else None
        if have != unit:
            fail(f"field 'units.imus.{key}' is {have!r}, expected {unit!r}; convert the file "
                 f"to SI units")
        imus[attr] = np.array([array(e[key], f"imus[{i}].{key}", shape)
                               for i, e in enumerate(d["imus"])])
    gyros = stack("gyros", "gyro", list(GYRO_ARRAYS), list(GYRO_OPTIONAL))
    ex = d["excitation"]
    if not isinstance(ex, dict) or any(k not in ex for k in ("threshold", "ok", "weak")):
        gone = [k for k in ("threshold", "ok", "weak")
                if not isinstance(ex, dict) or k not in ex]
        fail(f"missing field(s) {', '.join('excitation.' + k for k in gone)}")
    if isinstance(ex["threshold"], bool) or not isinstance(ex["threshold"], (int, float)):
        fail(f"field 'excitation.threshold' must be a number; got {ex['threshold']!r}")
    if not isinstance(ex["ok"], bool):
        fail(f"field 'excitation.ok' must be true or false; got {ex['ok']!r}")
    if not isinstance(ex["weak"], list) or not all(isinstance(w, str) for w in ex["weak"]):
        fail(f"field 'excitation.weak' must be a list of strings; got {ex['weak']!r}")
    kw["excitation"] = (predicted, ex["weak"], float(ex["threshold"]), ex["ok"])
    kw["timing"] = None
    if version >= 2:
        if "timing" not in d:
            fail("missing field 'timing' (null when no read-out timing was estimated); "
                 "re-create the file with Calibration.save")
        tm = d["timing"]
        if tm is not None:
            keys = ("period", "phase", "phase_std", "beat", "beat_std", "lag", "lag_std",
                    "remainder_std", "remainder_rms", "explained")
            if not isinstance(tm, dict) or any(k not in tm for k in keys):
                gone = [k for k in keys if not isinstance(tm, dict) or k not in tm]
                fail(f"missing field(s) {', '.join('timing.' + k for k in gone)}")
            try:
                kw["timing"] = TimingEstimate.from_dict(tm)
            except (TypeError, ValueError) as exc:
                fail(f"field 'timing' is not a read-out timing ({exc})")
    return {**kw, **imus, **gyros}
