"""Tests of fishlab.sessionlog: round trip, truncated last line, fsync, validation."""

import json
import math

import numpy as np
import pytest

import fishlab.sessionlog as sessionlog
from fishlab.sessionlog import COLUMNS, FLAGS, SessionLog, read_session


def _row(k):
    return {
        "t": k / 30.0, "X_meas": 0.1 * k, "Y_meas": -0.2 * k, "psi_meas": math.nan if k == 2 else 0.01 * k,
        "X_est": 1.0, "Y_est": 2.0, "psi_est": 3.0, "vx_est": 0.01, "vy_est": -0.02, "wz_est": 0.3,
        "gamma_AR": 0.5, "gamma_AL": 0.0, "zeta": 3.5, "beat_time": (k / 30.0) % 1.0,
        "solve_time": 1e-3, "flags": FLAGS["pose_missing"] if k == 2 else 0,
    }  # fmt: skip


def test_round_trip(tmp_path):
    header = {"gains": {"k": 1.5}, "calibration": [[0, 0], [1280, 0]]}
    with SessionLog.create(tmp_path / "s", header) as log:
        for k in range(5):
            log.append(_row(k))
    assert log.rows == 5
    head, data = read_session(tmp_path / "s")
    assert head["gains"] == {"k": 1.5} and head["format"] == "fishlab-session-1"
    assert head["columns"] == [c[0] for c in COLUMNS]
    assert "git_commit" in head
    assert len(data["t"]) == 5
    assert np.allclose(data["X_meas"], 0.1 * np.arange(5))
    assert math.isnan(data["psi_meas"][2]) and data["flags"][2] == 1
    assert np.all(np.isnan(data["X_ref"]))  # absent columns are NaN
    assert data["flags"].dtype == np.int64


def test_truncated_last_line_is_ignored(tmp_path):
    with SessionLog.create(tmp_path, {}) as log:
        for k in range(4):
            log.append(_row(k))
    with (tmp_path / "log.csv").open("a") as fh:
        fh.write("0.2,0.1,0.")  # a crash mid-write
    _, data = read_session(tmp_path)
    assert len(data["t"]) == 4
    # a complete but garbled final line is ignored too
    text = (tmp_path / "log.csv").read_text().rsplit("\n", 1)[0] + "\nxx,yy\n"
    (tmp_path / "log.csv").write_text(text)
    assert len(read_session(tmp_path)[1]["t"]) == 4


def test_malformed_middle_line_raises(tmp_path):
    with SessionLog.create(tmp_path, {}) as log:
        for k in range(3):
            log.append(_row(k))
    lines = (tmp_path / "log.csv").read_text().splitlines()
    lines[2] = "garbage"
    (tmp_path / "log.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match="line 3"):
        read_session(tmp_path)


def test_every_append_is_fsynced(tmp_path, monkeypatch):
    calls = []
    real = sessionlog.os.fsync
    monkeypatch.setattr(sessionlog.os, "fsync", lambda fd: (calls.append(fd), real(fd)))
    with SessionLog.create(tmp_path, {}) as log:
        assert len(calls) == 3  # header.json, its folder (the rename), the column row
        for k in range(3):
            log.append(_row(k))
        csv_fd = log._fh.fileno()
    assert calls[2:] == [csv_fd] * 4  # column row + 3 rows


def test_validation(tmp_path):
    with SessionLog.create(tmp_path, {}) as log:
        with pytest.raises(ValueError, match="unknown"):
            log.append({"t": 0.0, "speed": 1.0})
        with pytest.raises(ValueError, match="'t'"):
            log.append({"X_meas": 0.0})
        with pytest.raises(ValueError, match="finite"):
            log.append({"t": 0.0, "X_meas": math.inf})
    with pytest.raises(ValueError, match="closed"):
        log.append({"t": 1.0})
    with pytest.raises(ValueError, match="exists"):
        SessionLog.create(tmp_path, {})
    with pytest.raises(ValueError, match="JSON"):
        SessionLog.create(tmp_path / "b", {"x": object()})
    with pytest.raises(ValueError, match="not found"):
        read_session(tmp_path / "nowhere")
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "header.json").write_text("{")
    with pytest.raises(ValueError, match="JSON"):
        read_session(tmp_path / "c")


def test_header_is_plain_json(tmp_path):
    SessionLog.create(tmp_path, {"epsilon": 0.1}).close()
    head = json.loads((tmp_path / "header.json").read_text())
    assert head["units"]["t"] == "s" and head["epsilon"] == 0.1


def test_readme_documents_every_column():
    from fishlab.params import data_path

    text = data_path("README.md").read_text()
    for name, _, _ in COLUMNS:
        assert f"`{name}`" in text
    for name in FLAGS:
        assert f"`{name}`" in text


def test_status_log_round_trip_and_documented(tmp_path):
    from fishlab.sessionlog import STATUS_COLUMNS, read_status

    with SessionLog.create(tmp_path, {"mode": "test"}) as log:
        assert read_status(tmp_path)["t"].size == 0  # no status frame yet: no file
        log.append_status({"t": 0.25, "epoch": 7, "seq": 1, "fin_state": 1, "supply_voltage": math.nan})
        log.append_status({"t": 0.5, "epoch": 7, "seq": 2, "fin_state": 3, "watchdog_left": 0.0})
        with pytest.raises(ValueError, match="unknown"):
            log.append_status({"t": 1.0, "bogus": 1})
    data = read_status(tmp_path)
    np.testing.assert_array_equal(data["seq"], [1, 2])
    np.testing.assert_array_equal(data["fin_state"], [1, 3])
    assert np.isnan(data["supply_voltage"]).all()
    from fishlab.params import data_path

    readme = data_path("README.md").read_text()
    for name, unit, meaning in STATUS_COLUMNS:
        assert f"| `{name}` | {unit} | {meaning} |" in readme


def test_status_log_written_before_the_authenticated_mode_still_reads(tmp_path):
    from fishlab.sessionlog import STATUS_COLUMNS, read_status

    old = [name for name, _, _ in STATUS_COLUMNS][:15]  # the columns up to `lost`
    row = ["0.25", "7", "1", "0", "1", "1", "1", "1.5", "nan", "0.25", "1", "0", "0", "0", "0"]
    (tmp_path / "status.csv").write_text(",".join(old) + "\n" + ",".join(row) + "\n")
    data = read_status(tmp_path)
    assert data["epoch"].tolist() == [7.0] and np.isnan(data["fingerprint"]).all()
