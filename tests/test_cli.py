"""The ``fishlab`` command line (in-process; ``reproduce`` is exercised by CI through nbval)."""

import csv
import os
import re
import subprocess
import sys

import pytest

from fishlab import __version__
from fishlab.cli import build_parser, main
from fishlab.sessionlog import read_session


def _error(capsys, argv):
    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert "Traceback" not in captured.err and len(err.splitlines()) == 1, err
    return err


def test_table1(capsys):
    assert main(["table1"]) == 0
    out = capsys.readouterr().out
    assert "m1 = m_b - m_ax | 0.89 | kg" in out and "| lambda | 4.1464 | - |" in out


def test_simulate_open_loop(capsys):
    assert main(["simulate", "--duration", "5", "--zeta", "3"]) == 0
    out = capsys.readouterr().out
    assert "t = 5.0 s" in out and "x real time" in out


def test_simulate_bad_beat_is_a_clear_error(capsys):
    err = _error(capsys, ["simulate", "--zeta", "10"])
    assert err.startswith("fishlab simulate: error: --zeta 10:") and "3.5" in err and "amp" not in err


def test_amplitude_errors_are_in_degrees(capsys):
    err = _error(capsys, ["simulate", "--amp-right-deg", "50"])
    assert err.startswith("fishlab simulate: error: --amp-right-deg 50:") and "[0, 40] deg" in err
    assert "rad" not in err


@pytest.mark.parametrize("value", ["-5", "inf", "1e12", "nan", "0"])
@pytest.mark.parametrize("command", [["simulate"], ["trial", "pid"], ["live"]])
def test_bad_durations_are_refused_with_bounds(capsys, command, value):
    err = _error(capsys, [*command, "--duration", value])
    assert f"--duration {float(value):g}: must be within (0, " in err and err.endswith("] s")


@pytest.mark.parametrize("path, why", [("/etc", "not a file"), ("/nonexistent/robot.toml", "no such file")])
def test_bad_robot_files(capsys, path, why):
    err = _error(capsys, ["table1", "--robot", path])
    assert err == f"fishlab table1: error: --robot {path}: {why}"


def test_robot_file_with_bad_content(capsys, tmp_path):
    bad = tmp_path / "robot.toml"
    bad.write_text("this is not = [toml\n")
    err = _error(capsys, ["table1", "--robot", str(bad)])
    assert err.startswith(f"fishlab table1: error: --robot {bad}:")


def test_log_root_must_be_a_folder(capsys, tmp_path):
    file = tmp_path / "a_file"
    file.write_text("x")
    err = _error(capsys, ["live", "--log-root", str(file), "--duration", "1"])
    assert err == f"fishlab live: error: --log-root {file}: exists and is not a folder"
    err = _error(capsys, ["live", "--log-root", "/etc/passwd", "--duration", "1"])
    assert "--log-root /etc/passwd: exists and is not a folder" in err


def test_live_camera_and_port_combinations(capsys):
    err = _error(capsys, ["live", "--port", "loop://", "--camera", "emulator"])
    assert "--camera emulator: needs the built-in emulator (no --port)" in err
    err = _error(capsys, ["live", "--camera", "0"])
    assert "--camera 0: a camera index or video file needs a real robot (--port)" in err
    err = _error(capsys, ["live", "--port", "loop://", "--camera", "/nonexistent.avi"])
    assert "--camera /nonexistent.avi: no such file" in err
    err = _error(capsys, ["live", "--port", "loop://", "--speed", "3"])
    assert "--speed 3: applies to the emulator only" in err
    err = _error(capsys, ["live", "--speed", "-1"])
    assert "--speed -1: must be within (0, 1000]" in err
    err = _error(capsys, ["live", "--scaling", "/nonexistent.toml"])
    assert "--scaling /nonexistent.toml: no such file" in err


def test_live_emulator_session_with_status_line_and_no_dropped_frames(capsys, tmp_path):
    # --speed 10 used to skip frames when the loop could not keep up; every frame is processed now
    code = main(["live", "--duration", "3", "--speed", "10", "--controller", "pid", "--reference", "circle",
                 "--log-root", str(tmp_path)])  # fmt: skip
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "ended: completed; 91 frames" in out  # 3 s at 30 frames/s, plus the frame at t = 0
    assert "reference circle" in out
    assert "| frames " in err and "| sent " in err and "crc errors 0" in err  # the one-line status


def test_live_records_the_identification_protocol_with_progress(capsys, tmp_path):
    code = main(["live", "--controller", "identification", "--duration", "4", "--fast",
                 "--log-root", str(tmp_path)])  # fmt: skip
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "identification protocol (352 beats), 4 s" in out and "robot data/robot.toml" in out
    assert "ended: completed; 121 frames of 121 at 30 Hz over 4.0 s" in out
    assert "identify it with: fishlab identify --session " in out
    assert re.search(r"t +\d\.\d/4 s \( *\d+ %\)", err), err  # the status line says how far it has got
    (folder,) = tmp_path.iterdir()
    header, _ = read_session(folder)
    assert header["controller"] == "IdentificationProtocol" and header["mode"] == "emulator"


@pytest.mark.parametrize(("argv", "message"), [
    (["--controller", "pid", "--short-protocol"], "--short-protocol: applies to --controller identification"),
    (["--controller", "identification", "--scaling", "unit"], "--scaling: the identification protocol"),
    (["--camera-file", "data/camera.toml"], "--camera-file data/camera.toml: calibrates a real camera"),
])  # fmt: skip
def test_live_flags_that_do_not_apply_are_refused(capsys, argv, message):
    assert main(["live", "--duration", "1", *argv]) == 2
    assert message in capsys.readouterr().err


def test_help_shows_defaults_and_plain_text(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "``" not in out and ":mod:" not in out and "fishlab: trajectory tracking" in out
    help_text = build_parser()._subparsers._group_actions[0].choices["live"].format_help()
    assert "default 60" in help_text and "(default: paper)" in help_text
    assert "(default: None)" not in help_text
    # every subcommand is listed, the identification and the scaling among them
    for name in ("reproduce", "trial", "simulate", "sweep", "live", "identify", "scaling"):
        assert f"    {name}" in out, name


def test_version(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0 and capsys.readouterr().out.strip() == f"fishlab {__version__}"


def test_broken_pipe_is_quiet():
    code = "import sys; from fishlab.cli import main; sys.exit(main(['table1']))"
    proc = subprocess.run(f"{sys.executable} -c \"{code}\" | head -1", shell=True, capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert proc.stdout.startswith("## Table I") and "Traceback" not in proc.stderr, proc.stderr
    assert "BrokenPipeError" not in proc.stderr


def test_trial_prints_the_metrics_with_units_and_saves(capsys, tmp_path):
    path, plot = tmp_path / "trial.csv", tmp_path / "trial.png"
    assert main(["trial", "pid", "--duration", "10", "--save-csv", str(path), "--plot", str(plot)]) == 0
    out = capsys.readouterr().out
    for key in ("position_error_m", "orientation_error_deg", "effort", "solve_time_s"):
        assert key in out
    effort_line = next(line for line in out.splitlines() if line.startswith("effort"))
    assert " rad s " in effort_line
    # every metric printed has a unit and a description (none blank)
    from fishlab.metrics import EXTRA_METRIC_KEYS, METRIC_KEYS

    for key in METRIC_KEYS + EXTRA_METRIC_KEYS:
        line = next(line for line in out.splitlines() if line.split() and line.split()[0] == key)
        assert len(line.split()) >= 4, line
    # the 10 s trial is shorter than the 40 s steady-state window: NaN, and the window is named
    steady = next(line for line in out.splitlines() if line.startswith("steady_state_orientation_error_deg"))
    assert "nan" in steady and "note: the steady-state window (40 s" in out
    assert "robot data/robot.toml" in out and "Table I" in out
    with path.open() as f:
        rows = list(csv.reader(f))
    assert rows[0][:4] == ["t_s", "X_m", "Y_m", "psi_rad"] and len(rows) > 100
    assert plot.stat().st_size > 10_000 and plot.read_bytes()[:4] == b"\x89PNG"


def test_trial_output_paths_are_checked(capsys, tmp_path):
    err = _error(capsys, ["trial", "pid", "--plot", str(tmp_path / "x.jpg")])
    assert "--plot" in err and ".png" in err
    err = _error(capsys, ["trial", "pid", "--save-csv", str(tmp_path / "missing" / "t.csv")])
    assert "--save-csv" in err and "does not exist" in err


# --- closing lines -------------------------------------------------------------------------------
def _start(argv, tmp_path):
    """``python -m fishlab.cli ARGV`` with stdout to a file (read after it ended)."""
    import os
    import signal

    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with (tmp_path / "stdout.txt").open("w") as out, (tmp_path / "stderr.txt").open("w") as err:
        # the default SIGTERM/SIGHUP action, as from a shell (under nohup the test run ignores SIGHUP)
        proc = subprocess.Popen([sys.executable, "-m", "fishlab.cli", *argv], stdout=out, stderr=err, env=env,
                                preexec_fn=lambda: [signal.signal(s, signal.SIG_DFL)
                                                    for s in (signal.SIGTERM, signal.SIGHUP)])  # fmt: skip
    return proc, tmp_path / "stdout.txt", tmp_path / "stderr.txt"


def _wait_for(path, text, proc, timeout=240.0):
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if text in path.read_text():
            return
        time.sleep(0.1)
    raise AssertionError(f"{text!r} not printed in {timeout} s: {path.read_text()[-2000:]}")


@pytest.mark.parametrize("name", ["SIGTERM", "SIGHUP"])
def test_live_prints_its_closing_line_after_a_signal_then_ends_by_it(tmp_path, name):
    import signal
    import time

    signum = getattr(signal, name)
    proc, out, err = _start(["live", "--duration", "600", "--controller", "pid", "--log-root",
                             str(tmp_path / "logs")], tmp_path)  # fmt: skip
    try:
        _wait_for(err, "| frames ", proc)  # the session's status line: the loop runs
        time.sleep(1.0)
        proc.send_signal(signum)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = out.read_text()
    assert proc.returncode == -signum, (text, err.read_text()[-2000:])
    assert f"ended: interrupted by {name}; " in text and "commands sent, " in text and "; log: " in text
    assert "Traceback" not in err.read_text()


def test_emulate_duration_ends_with_a_closing_line(capsys):
    assert main(["emulate", "--duration", "0.6", "--status-every", "0.25"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1].startswith("ended: duration reached after 0.") and lines[-1].endswith("emulator closed")
    assert "the robot obeyed 0 frames" in lines[-1] and "status frames" in lines[-1]


def test_emulate_prints_its_closing_line_after_sigterm(tmp_path):
    import signal

    proc, out, err = _start(["emulate", "--status-every", "0.2"], tmp_path)
    try:
        _wait_for(out, "t = ", proc)  # serving
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    last = out.read_text().strip().splitlines()[-1]
    assert proc.returncode == -signal.SIGTERM
    assert last.startswith("ended: interrupted by SIGTERM after ") and last.endswith("emulator closed")
    assert "Traceback" not in err.read_text()


def test_live_and_emulate_take_a_link_key_file(capsys, tmp_path, monkeypatch):
    from fishlab.hardware.link import new_key_file

    monkeypatch.delenv("FISHLAB_LINK_KEY_FILE", raising=False)
    key = new_key_file(tmp_path / "robot.key")
    assert main(["live", "--fast", "--duration", "1", "--controller", "pid", "--key-file", str(key),
                 "--log-root", str(tmp_path / "logs")]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert f"authenticated frames (link key {key})" in out and "ended: completed" in out
    key.chmod(0o644)
    err = _error(capsys, ["live", "--fast", "--duration", "1", "--key-file", str(key)])
    assert str(key) in err and "chmod 600" in err
    assert main(["emulate", "--duration", "0.3", "--key-file", "none"]) == 0
    assert "frames unauthenticated" in capsys.readouterr().out
def test_a_cold_numba_cache_is_announced(tmp_path):
    """The first run compiles the kernels (a minute or more) and says so; a cache with them is
    quiet. numba's own index tells (an empty NUMBA_CACHE_DIR is a first run)."""
    code = ("from fishlab.cli import _compile_notice, kernels_cached\n"
            "print(kernels_cached())\n_compile_notice()")  # fmt: skip
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    cold = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert cold.stdout.strip() == "False" and "first run: compiling the numba kernels" in cold.stderr
    assert "about 40 s" in cold.stderr
