"""The command line: demo, calibrate, and one-line errors with exit 2."""

import numpy as np
import pytest

from imuarray.calibration import Calibration
from imuarray.cli import main
from imuarray.datasets import mimu4444, simulate, write_mcap


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "board.mcap"
    lg = simulate(mimu4444(corners=True), duration=40.0, rate=100.0, seed=2, n_poses=20,
                  pose_duration=0.8, transition_duration=0.4)
    write_mcap(lg, path)
    return path, lg


def test_demo_prints_positions_against_truth_and_crb(capsys):
    assert main(["demo", "--corners", "--motion", "10", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "estimate − truth (µm)" in out and "CRB σ (µm)" in out
    assert len([ln for ln in out.splitlines() if ln[:4].strip().isdigit()]) == 8
    rms = float(out.split("position error RMS ")[1].split()[0])
    nominal = float(out.split("nominal layout: ")[1].split()[0])
    assert rms < 0.2 * nominal  # calibration beats the nominal layout by far


def test_calibrate_writes_a_loadable_result(recording, tmp_path, capsys):
    path, lg = recording
    out = tmp_path / "cal.yaml"
    assert main(["calibrate", str(path), "-o", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "model full" in text and f"wrote {out}" in text
    cal = Calibration.load(out)
    assert cal.model == "full" and cal.positions.shape == (8, 3)
    truth = lg.truth.positions - lg.truth.positions[0]
    assert np.sqrt(np.mean((cal.positions - truth) ** 2)) < 1e-4
    # refuses to overwrite without --force, one line, exit 2
    assert main(["calibrate", str(path), "-o", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "exists; pass --force" in err[0]
    assert main(["calibrate", str(path), "-o", str(out), "--force", "--model", "positions",
                 "--no-progress"]) == 0


@pytest.mark.parametrize("argv, match", [
    (["calibrate", "missing.mcap"], "no such file: missing.mcap"),
    (["calibrate", "{rec}", "-o", "/nonexistent-dir/cal.yaml"], "/nonexistent-dir"),
    (["calibrate", "{rec}", "-o", "{tmp}/cal.txt"], r"must end in \.yaml, \.yml or \.json"),
    (["calibrate", "{rec}", "--board", "mimu4444"], "has 32 IMUs but the log has 8"),
    # fleet runs (imuarray.calibration.fleet)
    (["calibrate", "{rec}", "{tmp}/b.mcap"], "several LOGs need --summary FLEET.csv"),
    (["calibrate", "{rec}", "{tmp}/b.mcap", "--summary", "{tmp}/f.csv", "-o", "{tmp}/c.yaml"],
     "-o/--output is for one LOG"),
    (["calibrate", "{rec}", "--workers", "2"], "--workers and --scheduler are for a fleet run"),
    (["calibrate", "{rec}", "--summary", "{tmp}/f.txt"], r"must end in \.csv"),
    (["calibrate", "{rec}", "--summary", "{tmp}/no/f.csv"], "no such file: .*/no"),
    (["calibrate", "{rec}", "--summary", "{tmp}/f.csv", "--workers", "0"],
     "--workers must be at least 1"),
    (["calibrate", "{rec}", "--threshold", "0"], "--threshold must be a positive number"),
    (["montecarlo", "--trials", "0"], "--trials must be at least 1"),
])
def test_calibrate_errors_are_one_line(recording, tmp_path, capsys, argv, match):
    argv = [a.format(rec=recording[0], tmp=tmp_path) for a in argv]
    assert main(argv + ["--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("imuarray: error: ")
    import re
    assert re.search(match, err[0])


def test_random_bytes_are_refused(tmp_path, capsys):
    bad = tmp_path / "noise.bin"
    bad.write_bytes(np.random.default_rng(0).bytes(5000))
    assert main(["calibrate", str(bad), "--no-progress"]) == 2
    assert "imuarray: error:" in capsys.readouterr().err
