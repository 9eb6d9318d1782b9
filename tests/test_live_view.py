"""The live session's views (fishlab.viz.live_view) and the background session's context."""

import contextvars
import io
import tempfile

import numpy as np

from fishlab.hardware.live import Session, SessionResult
from fishlab.reference import paper_reference
from fishlab.viz.live_view import LiveView, StatusLine


def _result(n=3):
    r = SessionResult(reason="running")
    for k in range(n):
        r.t.append(k / 30)
        r.estimate.append([1.0 + 0.01 * k, 0.6, 3.1, 0, 0, 0])
        r.reference.append((1.0, 0.6, 3.14))
        r.commands.append((0.3, 0.2, 3.5, 0.001))
        r.measured.append((1.0, 0.6, 3.1))
    r.sent = 2
    return r


def test_live_view_draws_a_png_through_a_display_handle(monkeypatch):
    shown = []

    class Handle:
        def update(self, obj):
            shown.append(obj)

    def display(obj, display_id=False):
        shown.append(obj)
        return Handle()

    monkeypatch.setattr("IPython.display.display", display)
    view = LiveView(paper_reference(), (2.3, 1.2))
    view.update(_result())
    assert len(shown) == 2 and all(obj.data[:8] == b"\x89PNG\r\n\x1a\n" for obj in shown)
    assert view.updates == 1 and "3 frames, 2 commands" in view.ax_err.get_title()
    np.testing.assert_allclose(view.path.get_xdata(), [1.0, 1.01, 1.02])


def test_status_line_rewrites_one_terminal_line():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    out = Tty()
    line = StatusLine(paper_reference(), (2.3, 1.2), stream=out, link_stats=lambda: {"crc errors": 0})
    assert line.format(SessionResult()) == "waiting for frames"
    line.update(_result(3))
    line.update(_result(2))
    line.close()
    text = out.getvalue()
    assert text.count("\r") == 2 and text.endswith("\n") and text.count("\n") == 1
    assert "t    0.1 s" in text and "fins 17.2/11.5 deg zeta 3.50" in text and "crc errors 0" in text
    plain = io.StringIO()  # not a terminal: one line per update
    StatusLine(paper_reference(), (2.3, 1.2), stream=plain).update(_result())
    assert plain.getvalue().count("\n") == 1 and "\r" not in plain.getvalue()


def test_background_session_runs_in_the_callers_context():
    marker = contextvars.ContextVar("marker", default="thread default")
    marker.set("caller")
    seen = []

    class View:
        def __init__(self, reference, tank_size):
            seen.append(marker.get())

        def update(self, result):
            pass

    session = Session("pid", log_root=tempfile.mkdtemp(), view=View)  # simulated clock: fast
    session.start(2.0)
    result = session.wait(timeout=60)
    assert result.reason == "completed" and seen == ["caller"]
