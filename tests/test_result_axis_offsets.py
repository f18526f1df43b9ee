"""The per-axis sensing points a calibration used (``Calibration.axis_offsets``):
construction, the file (exact round trips, files without them, errors),
apply(log) and the summary line."""

import dataclasses
import json

import numpy as np
import pytest
import yaml

from imuarray.calibration.result import Calibration, SchemaError
from imuarray.datasets import ArrayLog, Board

from test_result import assert_bitwise_equal, make_calibration, write_yaml

K = 5


def _offsets(seed, K=K, reference=1):
    """Offsets of the real board's size with the reference triad's zero, and σ."""
    rng = np.random.default_rng(seed)
    d = rng.normal(0.0, 3e-4, (K, 3, 3))
    d[reference] = 0.0
    return d, np.abs(rng.normal(0.0, 2e-5, (K, 3, 3)))


def _with_offsets(seed=0, std=True, **kw):
    d, s = _offsets(seed)
    return make_calibration(seed, axis_offsets=d, axis_offset_std=s if std else None, **kw)


def saved_dict(cal, tmp_path):
    """The mapping of ``cal``'s YAML file (a new file every call)."""
    path = tmp_path / f"cal{len(list(tmp_path.iterdir()))}.yaml"
    cal.save(path)
    return yaml.safe_load(path.read_text())


def _assert_offsets_bitwise(a, b):
    assert_bitwise_equal(a, b)
    for name in ("axis_offsets", "axis_offset_std"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert x.dtype == y.dtype == np.float64 and x.tobytes() == y.tobytes(), name


def test_fields_default_to_none_and_are_read_only_copies():
    assert make_calibration(0).axis_offsets is None
    assert make_calibration(0).axis_offset_std is None
    d, s = _offsets(1)
    cal = make_calibration(1, axis_offsets=d, axis_offset_std=s)
    d[0, 0, 0] = 1.0
    assert cal.axis_offsets[0, 0, 0] != 1.0 and not cal.axis_offsets.flags.writeable
    assert not cal.axis_offset_std.flags.writeable
    # they take part in ==, and replace keeps them
    assert cal != make_calibration(1)
    assert cal != make_calibration(1, axis_offsets=cal.axis_offsets)
    kept = dataclasses.replace(cal, iterations=99)
    assert np.array_equal(kept.axis_offsets, cal.axis_offsets)
    assert np.array_equal(kept.axis_offset_std, cal.axis_offset_std)


@pytest.mark.parametrize("offsets, std, match", [
    (np.zeros((K, 3)), None, r"axis_offsets must have shape \(5, 3, 3\)"),
    (np.zeros((K, 3, 3)), np.zeros((K - 1, 3, 3)), r"axis_offset_std must have shape \(5, 3, 3\)"),
    (None, np.zeros((K, 3, 3)), r"axis_offset_std given without axis_offsets"),
    (np.full((K, 3, 3), np.nan), None, r"axis_offsets contain NaN or inf"),
    (np.zeros((K, 3, 3)), np.full((K, 3, 3), -1e-6),
     r"axis_offset_std must be finite and >= 0; axis_offset_std\[0, 0, 0\] = -1e-06"),
])
def test_construction_checks(offsets, std, match):
    with pytest.raises(ValueError, match=match):
        make_calibration(2, axis_offsets=offsets, axis_offset_std=std)


# --------------------------------------------------------------- the file
@pytest.mark.parametrize("suffix", [".yaml", ".json"])
@pytest.mark.parametrize("std", [True, False])
def test_round_trip_is_exact(tmp_path, suffix, std):
    cal = _with_offsets(3, std=std)
    # awkward floats: subnormal, -0.0, no short decimal
    d = cal.axis_offsets.copy()
    d[2, 0] = [5e-324, -0.0, 1 / 3 * 1e-3]
    cal = dataclasses.replace(cal, axis_offsets=d)
    path = tmp_path / f"cal{suffix}"
    cal.save(path)
    back = Calibration.load(path)
    _assert_offsets_bitwise(cal, back)
    assert back.axis_offsets[2, 0, 1] == 0.0 and np.signbit(back.axis_offsets[2, 0, 1])
    assert Calibration.from_dict(json.loads(json.dumps(cal.to_dict()))) == cal


def test_file_has_them_per_imu_with_units(tmp_path):
    cal = _with_offsets(4)
    d = saved_dict(cal, tmp_path)
    assert d["units"]["imus"]["axis_offsets"] == "m"
    assert d["units"]["imus"]["axis_offset_std"] == "m"
    for k, e in enumerate(d["imus"]):
        assert e["axis_offsets"] == cal.axis_offsets[k].tolist()
        assert e["axis_offset_std"] == cal.axis_offset_std[k].tolist()
    assert "axis_offset_std" not in saved_dict(_with_offsets(4, std=False), tmp_path)["imus"][0]


def test_a_file_without_them_is_what_it_was(tmp_path):
    """No key at all, so the file of a calibration without offsets does not
    change and files written before load with both None."""
    cal = make_calibration(5)
    d = saved_dict(cal, tmp_path)
    assert all("axis_offsets" not in e and "axis_offset_std" not in e for e in d["imus"])
    assert "axis_offsets" not in d["units"]["imus"]
    back = Calibration.load(write_yaml(d, tmp_path))
    assert back.axis_offsets is None and back.axis_offset_std is None and back == cal
    # and the same file with offsets differs from it only by the new keys
    with_d = saved_dict(dataclasses.replace(cal, axis_offsets=_offsets(5)[0]), tmp_path)
    for e in with_d["imus"]:
        del e["axis_offsets"]
    del with_d["units"]["imus"]["axis_offsets"]
    assert with_d == d


def test_a_schema_1_file_still_loads(tmp_path):
    cal = make_calibration(6)
    d = saved_dict(cal, tmp_path)
    d["schema_version"] = 1
    del d["timing"]
    del d["units"]["timing"]
    v1 = Calibration.load(write_yaml(d, tmp_path))
    assert v1.axis_offsets is None and v1 == cal


def _edit(d, how):
    if how == "mixed":
        del d["imus"][3]["axis_offsets"]
    elif how == "null":
        d["imus"][0]["axis_offsets"] = None
    elif how == "unit":
        d["units"]["imus"]["axis_offsets"] = "mm"
    elif how == "no unit":
        del d["units"]["imus"]["axis_offset_std"]
    elif how == "shape":
        d["imus"][2]["axis_offsets"] = [[0.0, 0.0, 0.0]]
    elif how == "std only":
        for e in d["imus"]:
            del e["axis_offsets"]
    elif how == "negative std":
        d["imus"][4]["axis_offset_std"][1][2] = -1e-6
    return d


@pytest.mark.parametrize("how, pattern", [
    ("mixed", r"'imus\[3\]\.axis_offsets' is missing or null but 'imus\[0\]\.axis_offsets' "
              r"is not; give it for every entry or for none"),
    ("null", r"'imus\[0\]\.axis_offsets' is missing or null but 'imus\[1\]"),
    ("unit", r"'units\.imus\.axis_offsets' is 'mm', expected 'm'"),
    ("no unit", r"'units\.imus\.axis_offset_std' is None, expected 'm'"),
    ("shape", r"field 'imus\[2\]\.axis_offsets' must be numbers of shape \(3, 3\)"),
    ("std only", r"inconsistent content: axis_offset_std given without axis_offsets"),
    ("negative std", r"inconsistent content: axis_offset_std must be finite and >= 0; "
                     r"axis_offset_std\[4, 1, 2\] = -1e-06"),
])
def test_bad_fields_are_named(tmp_path, how, pattern):
    d = saved_dict(_with_offsets(7), tmp_path)
    assert Calibration.load(write_yaml(d, tmp_path, "good.yaml")) == _with_offsets(7)
    with pytest.raises(SchemaError, match=pattern):
        Calibration.load(write_yaml(_edit(d, how), tmp_path))


# --------------------------------------------------------------- apply, summary
def _log(rng, offsets=None):
    board = Board("test-board", rng.normal(scale=1e-2, size=(K, 3)),
                  np.broadcast_to(np.eye(3), (K, 3, 3)), np.broadcast_to(np.eye(3), (K, 3, 3)),
                  np.arange(K), axis_offsets=offsets)
    n = 10
    return ArrayLog(np.arange(n) / 100.0, rng.normal(size=(n, K, 3)), rng.normal(size=(n, K, 3)),
                    board=board)


def test_apply_leaves_the_board_without_offsets():
    """apply() removes the offsets' terms from the readings (tested against
    the motion in tests/test_axis_points.py): the corrected log's triads each
    read at one point, whatever the input board or the calibration gave."""
    rng = np.random.default_rng(8)
    cal = _with_offsets(8, full=False, G=K)
    for c, lg in ((cal, _log(rng)), (make_calibration(8, full=False, G=K), _log(rng, _offsets(9)[0])),
                  (cal, _log(rng, _offsets(9)[0]))):
        out = c.apply(lg)
        assert out.board.axis_offsets is None and out.board.axis_offset_std is None
        assert (out.metadata["calibration"]["axis_offsets"] is None) == (c.axis_offsets is None)


def test_summary_line():
    d, s = _offsets(10)
    d *= 4.5e-4 / np.linalg.norm(d, axis=-1).max()  # every |δ| within 0.45 mm
    d[3, 2] = [3e-4, 4e-4, 0.0]  # |δ| = 0.5 mm, the largest
    d[1, 1] = [-4.9e-4, 0.0, 0.0]
    s[:] = np.minimum(s, 1e-4)
    s[4, 0, 2] = 1.5e-4
    assert np.linalg.norm(d, axis=-1).max() == np.linalg.norm(d[3, 2])
    cal = make_calibration(10, axis_offsets=d, axis_offset_std=s)
    lines = str(cal).splitlines()
    line = "axis sensing points: from the board, |δ| up to 0.5 mm (σ up to 0.15 mm)"
    assert line in lines
    # after the position table (its last row is IMU K-1), before the intrinsics
    i = lines.index(line)
    assert lines[i - 1] == "" and lines[i - 2].startswith(f"{K - 1:>4} ")
    assert lines[i + 2].startswith("accelerometer intrinsics")
    assert not any("axis sensing points" in x for x in str(make_calibration(10)).splitlines())
    no_std = str(make_calibration(10, axis_offsets=d)).splitlines()
    assert "axis sensing points: from the board, |δ| up to 0.5 mm" in no_std
