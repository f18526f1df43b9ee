"""The streaming filter's estimate files (CSV and MCAP) read back."""

import json
from dataclasses import fields

import numpy as np

from imuarray.datasets import write_estimates_csv, write_estimates_mcap
from imuarray.datasets.estimates_io import (ESTIMATE_SCHEMA_NAME, ESTIMATE_TOPIC,
                                            estimate_columns)
from imuarray.fusion import FilterResult


def _result(n=6, K=3, seed=4):
    rng = np.random.default_rng(seed)
    arrays = {"time": np.arange(n) * 0.01 - 0.02, "omega": rng.normal(size=(n, 3)),
              "domega": rng.normal(size=(n, 3)) * 50, "specific_force": rng.normal(size=(n, 3)),
              "positions": rng.normal(size=(n, K, 3)) * 1e-2,
              "position_std": rng.uniform(1e-6, 1e-4, size=(n, K, 3)),
              "nis": rng.chisquare(3 * K, size=n), "dof": np.full(n, 3 * K + 3)}
    rest = {"accel_gated": np.zeros(K, int), "gyro_gated": np.zeros(K, int), "n_samples": n,
            "n_skipped": 0, "final_positions": arrays["positions"][-1],
            "final_position_cov": np.zeros((K, 3, 3))}
    kw = {**arrays, **rest}
    return FilterResult(**{f.name: kw[f.name] for f in fields(FilterResult)})


def test_csv_columns_and_values(tmp_path):
    res = _result()
    path = write_estimates_csv(res, tmp_path / "est.csv")
    head = path.read_text().splitlines()[0].split(",")
    assert head == estimate_columns(3)
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    assert data.shape == (6, len(head))
    np.testing.assert_allclose(data[:, 0], res.time, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(data[:, 4:7], res.omega, rtol=1e-9)
    np.testing.assert_allclose(data[:, 10:19].reshape(6, 3, 3), res.positions, rtol=1e-9)
    np.testing.assert_allclose(data[:, 19:28].reshape(6, 3, 3), res.position_std, rtol=1e-9)
    assert data[:, -1].tolist() == res.dof.tolist()


def test_mcap_messages_carry_every_estimate(tmp_path):
    from mcap.reader import make_reader

    res = _result()
    path = write_estimates_mcap(res, tmp_path / "est.mcap", source="log.mcap")
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        (channel,) = summary.channels.values()
        (schema,) = summary.schemas.values()
        msgs = [(m.log_time, json.loads(m.data)) for _, _, m in reader.iter_messages()]
    assert channel.topic == ESTIMATE_TOPIC and channel.metadata == {"source": "log.mcap"}
    assert schema.name == ESTIMATE_SCHEMA_NAME and schema.encoding == "jsonschema"
    assert len(msgs) == 6
    # log times are ns from the first (negative) estimate time
    assert [t for t, _ in msgs] == [i * 10_000_000 for i in range(6)]
    last = msgs[-1][1]
    assert last["time"] == res.time[-1] and last["dof"] == 12
    assert np.array_equal(last["positions"], res.positions[-1])
    assert np.array_equal(last["position_std"], res.position_std[-1])
