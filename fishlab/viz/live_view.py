"""The live session's views: a figure redrawn in the notebook, and a one-line terminal status.

* :class:`LiveView` — tank with the reference and the estimated path, and the position error,
  redrawn in place in the notebook after every control step;
* :class:`StatusLine` — one terminal line rewritten in place (time, pose, command, frames, link
  statistics), the view of ``fishlab live``.

Both are passed as ``Session(view=...)``: the session calls ``view(reference, tank_size)`` once
and then ``update(result)`` after every control step (:class:`fishlab.hardware.live.Session`).
A session started in the background (``Session.start``) runs in a thread; :class:`LiveView`
therefore draws with matplotlib's object API (no pyplot state shared with the notebook's own
cells) and shows its figure as a PNG through a display handle, so the redraws land in the cell
that started the session.

May import: the core and :mod:`fishlab.viz.style`.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

__all__ = ["LiveView", "StatusLine"]


class LiveView:
    """A figure redrawn in place in the notebook: tank view with the path, and position error."""

    def __init__(self, reference, tank_size, min_interval: float = 0.0):
        from IPython.display import display
        from matplotlib.figure import Figure

        from fishlab.viz.style import COLORS, FIGSIZE, plot_reference

        self.fig = Figure(figsize=FIGSIZE["double"], layout="constrained")
        self.ax_tank, self.ax_err = self.fig.subplots(1, 2)
        duration = getattr(reference, "duration", 240.0)
        pose = reference.pose(np.linspace(0.0, duration, 600))
        plot_reference(self.ax_tank, pose[:, 0], pose[:, 1])
        L, W = tank_size
        self.ax_tank.plot([0, L, L, 0, 0], [0, 0, W, W, 0], color=COLORS["tank"], lw=2, label="tank")
        (self.path,) = self.ax_tank.plot([], [], color=COLORS["backstepping"], label="estimate")
        (self.err,) = self.ax_err.plot([], [], color=COLORS["backstepping"])
        self.ax_tank.legend(loc="upper left", fontsize=7)
        self.ax_err.set_xlabel("t (s)")
        self.ax_err.set_ylabel("position error (m)")
        self.ax_err.set_title("waiting for the first command", fontsize=9)
        self.min_interval = float(min_interval)
        self.updates = 0
        self.handle = display(self._image(), display_id=True)
        self._last = -math.inf

    def _image(self):
        """The figure as a PNG (independent of the notebook's matplotlib backend)."""
        import io

        from IPython.display import Image

        buffer = io.BytesIO()
        self.fig.savefig(buffer, format="png", dpi=90)
        return Image(data=buffer.getvalue(), format="png")

    def update(self, result) -> None:
        """Redraw with the session's samples so far (at most every ``min_interval`` s of wall time)."""
        now = time.monotonic()
        if now - self._last < self.min_interval:
            return
        a = result.arrays()
        if len(a["t"]) == 0:
            return
        error = result.position_error()
        self.path.set_data(a["estimate"][:, 0], a["estimate"][:, 1])
        self.err.set_data(a["t"], error)
        self.ax_err.relim()
        self.ax_err.autoscale_view()
        self.ax_err.set_title(f"t = {a['t'][-1]:.1f} s, {len(a['t'])} frames, {result.sent} commands; "
                              f"error {error[-1]:.3f} m", fontsize=9)  # fmt: skip
        self.updates += 1
        self._last = now
        if self.handle is not None:
            self.handle.update(self._image())


class StatusLine:
    """One terminal line rewritten in place after every control step (``fishlab live``).

    Shows the session time (with ``duration``, s: how far along, in %), the estimated pose, the
    fin command in force, the frame count and, with a link, its statistics (commands sent, write
    errors). ``stream`` is ``sys.stderr`` by default; on a stream that is not a terminal every
    update is a new line.
    """

    def __init__(self, reference, tank_size, stream=None, link_stats=None, duration: float | None = None):
        self.stream = sys.stderr if stream is None else stream
        self.link_stats = link_stats  # callable -> dict, optional
        self.duration = duration  # s: shown as progress, "t 12.0/402 s (3 %)"
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.width = 0
        self.lines = 0

    def format(self, result) -> str:
        """The status text for ``result`` (a :class:`fishlab.hardware.live.SessionResult`)."""
        if not result.t:
            return "waiting for frames"
        t = result.t[-1]
        X, Y, psi = (float(v) for v in result.estimate[-1][:3])
        gR, gL, zeta, _solve_time = result.commands[-1]
        clock = f"t {t:6.1f} s"
        if self.duration:
            clock = f"t {t:6.1f}/{self.duration:g} s ({100 * min(t / self.duration, 1.0):3.0f} %)"
        parts = [clock, f"X {X:6.3f} m  Y {Y:6.3f} m  psi {math.degrees(psi):7.1f} deg",
                 f"fins {math.degrees(gR):4.1f}/{math.degrees(gL):4.1f} deg zeta {zeta:.2f}",
                 f"frames {len(result.t)}", f"sent {result.sent}"]  # fmt: skip
        err = result.position_error()
        if len(err) and np.isfinite(err[-1]):
            parts.append(f"error {err[-1]:.3f} m")
        if self.link_stats is not None:
            parts.extend(f"{k} {v}" for k, v in self.link_stats().items())
        return " | ".join(parts)

    def update(self, result) -> None:
        text = self.format(result)
        if self.tty:
            pad = max(0, self.width - len(text))
            self.stream.write("\r" + text + " " * pad)
            self.width = len(text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
        self.lines += 1

    def close(self) -> None:
        """End the rewritten line (call once the session is over)."""
        if self.tty and self.lines:
            self.stream.write("\n")
            self.stream.flush()
