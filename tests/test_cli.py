"""The ``fishlab`` command line (in-process; ``reproduce`` is exercised by CI through nbval)."""

from fishlab.cli import main


def test_table1(capsys):
    assert main(["table1"]) == 0
    out = capsys.readouterr().out
    assert "m1 = m_b - m_ax | 0.89 | kg" in out and "| lambda | 4.1464 | - |" in out


def test_simulate_open_loop(capsys):
    assert main(["simulate", "--duration", "5", "--zeta", "3"]) == 0
    out = capsys.readouterr().out
    assert "t = 5.0 s" in out and "x real time" in out


def test_simulate_bad_beat_is_a_clear_error(capsys):
    assert main(["simulate", "--zeta", "10"]) == 2
    err = capsys.readouterr().err
    assert "fishlab simulate: error:" in err and "zeta" in err


def test_trial_prints_the_metrics(capsys):
    assert main(["trial", "pid", "--duration", "10"]) == 0
    out = capsys.readouterr().out
    for key in ("position_error_m", "orientation_error_deg", "effort", "solve_time_s"):
        assert key in out
