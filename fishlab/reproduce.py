"""``fishlab reproduce``: execute every notebook headless, in order, into ``results/``.

Writes the executed notebooks to ``results/notebooks/``, the figures (PNG and PDF) to
``results/figures/`` (each notebook saves its own through :func:`fishlab.viz.style.save_figure`),
and ``results/summary.md``: Table I with the derived model constants
(:func:`fishlab.viz.tables.table1_markdown`), then every table the notebooks wrote into
``results/tables/`` (in file-name order).

After a run that may stand for the reproduction (every notebook, full mode, Table I's robot, code
unchanged during the run: :func:`fishlab.publish.refusal`), it also publishes: the README's
results blocks (saved by the notebooks under ``results/readme/``), ``docs/figures/`` and the
record ``docs/results/manifest.json`` (:func:`fishlab.publish.publish`). Any other run says why it
left them alone. ``results/run.json`` records each successful run's settings.

Progress: one bar per notebook over its code cells, with the running cell and its elapsed time.
A stall watchdog stops a notebook, naming the cell, when its kernel neither outputs nor uses CPU
for ``stall_timeout`` s (default 600 s); the notebook then runs once more with a fresh kernel (a
kernel and its client both waiting on a lost message was seen with ipykernel 7), and a second
stall fails the run. Kernels run on IPC transport (local Unix sockets), so
ipykernel has no unencrypted TCP channel to warn about.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import time
from datetime import UTC, datetime
from pathlib import Path

from fishlab import publish as pub
from fishlab.config import CHECKOUT, fingerprint, input_files, results_root
from fishlab.viz.tables import table1_markdown

__all__ = ["NOTEBOOK_DIR", "STALL_TIMEOUT", "StallWatchdog", "FailedCellsError", "notebooks", "reproduce",
           "write_summary", "record_provenance", "PROVENANCE_FILE"]

#: The checkout's ``notebooks/`` (None for an installed wheel: the notebooks are not in it).
NOTEBOOK_DIR: Path | None = CHECKOUT / "notebooks" if CHECKOUT is not None else None


def notebooks() -> list[Path]:
    """The ordered notebooks ``notebooks/NN_*.ipynb`` of the checkout.

    Raises
    ------
    RuntimeError
        When fishlab runs from an installed wheel, which carries the package and its data but not
        the notebooks: the message says how to get them.
    """
    if NOTEBOOK_DIR is None:
        raise RuntimeError(
            "fishlab reproduce runs the notebooks of a checkout, and this fishlab is an installed "
            "package without them: git clone the repository, then run "
            "`python -m pip install -e \".[hardware,lab]\" && fishlab reproduce` inside it"
        )
    return sorted(NOTEBOOK_DIR.glob("[0-9][0-9]_*.ipynb"))


#: Per notebook, the robot and scaling its last run was given (``results/tables/provenance.json``).
PROVENANCE_FILE = "provenance.json"


def _provenance(results: Path) -> dict:
    path = results / "tables" / PROVENANCE_FILE
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def record_provenance(results: Path, notebook: str, choice, fast: bool) -> None:
    """Record in ``results/tables/provenance.json`` that ``notebook`` (a stem, ``"06_trajectory_tracking"``)
    ran with ``choice`` (:class:`fishlab.scaling.RobotChoice`) just now."""
    table = _provenance(results)
    table[notebook] = {"robot": str(choice.robot_file), "robot_sha256": choice.robot_sha256,
                       "scaling": choice.scaling_name(), "describe": choice.describe(relative=False),
                       "fast": bool(fast), "finished": datetime.now(UTC).isoformat(timespec="seconds")}
    out = results / "tables" / PROVENANCE_FILE
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(table, indent=1, sort_keys=True) + "\n")


def write_summary(results: Path, timings: dict[str, float], choice=None, failures=()) -> Path:
    """Write ``results/summary.md``: the robot's parameters (Table I, or the chosen robot file,
    :func:`fishlab.scaling.choose_robot`) and ``results/tables/*.md``, each table headed by the
    robot and scaling the notebook that wrote it ran with (``provenance.json``; "unknown" for a
    table no run of :func:`reproduce` recorded)."""
    from fishlab.scaling import choose_robot

    choice = choose_robot() if choice is None else choice
    robot = None if choice.is_table_i else choice.robot
    parts = ["# fishlab reproduction summary", "",
             f"Run with {choice.describe(relative=False)}. Each table below names the robot and scaling its "
             "notebook ran with; notebook 08's variant tables and notebook 09's cells vary that robot as "
             "they say.", "",
             table1_markdown(robot)]  # fmt: skip
    provenance = _provenance(results)
    for table in sorted((results / "tables").glob("*.md")):
        prefix = table.stem.split("_", 1)[0]
        runs = [(name, p) for name, p in sorted(provenance.items()) if name.split("_", 1)[0] == prefix]
        text = table.read_text()
        if runs:
            name, p = runs[-1]
            fast = " (fast mode: shortened horizons)" if p["fast"] else ""
            line = f"*{name} ran with {p['describe']}{fast}, finished {p['finished']}.*"
        else:
            line = "*Robot and scaling unknown: no run of fishlab reproduce recorded this table.*"
        head, _, rest = text.partition("\n")  # after the table's own heading
        parts.append(f"{head}\n\n{line}\n{rest}" if head.startswith("#") else f"{line}\n\n{text}")
    if failures:
        parts += ["## Cells that failed (the run went on: --keep-going)", "",
                  "| notebook | cell | error |", "|---|---|---|"]  # fmt: skip
        parts += [f"| {name} | {cell} | {error.replace('|', '/')} |" for name, cell, error in failures]
        parts.append("")
    if timings:
        parts += ["## Notebook run times", "", "| notebook | seconds |", "|---|---|"]
        parts += [f"| {name} | {sec:.1f} |" for name, sec in timings.items()]
        parts.append("")
    out = results / "summary.md"
    out.write_text("\n".join(parts))
    return out


#: Default of ``stall_timeout``: s without output and without kernel CPU use before a notebook
#: counts as stalled.
STALL_TIMEOUT = 600.0


def _cpu_seconds(pid: int | None) -> float | None:
    """CPU time (user + system, own and reaped children) of process ``pid`` in s, from
    ``/proc/<pid>/stat``; None where that cannot be read (no /proc, or the process is gone)."""
    if pid is None:
        return None
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rsplit(")", 1)[1].split()  # after "pid (comm)": state is field 3 of proc(5)
    return sum(int(v) for v in fields[11:15]) / os.sysconf("SC_CLK_TCK")  # utime stime cutime cstime


class StallWatchdog:
    """Watches a notebook's kernel: activity is an output message or CPU use above ``busy``
    (a fraction of one core) over a ``poll`` interval. After ``timeout`` s without either it
    interrupts the kernel (SIGINT, the cell fails), and kills it ``grace`` s later if the cell
    is still running; :attr:`stalled` then holds ``(cell_index, seconds)``.

    Also refreshes ``bar`` (a tqdm bar) every ``poll`` s with the running cell and its elapsed
    time: a heartbeat for long cells. Without /proc (not Linux) the CPU cannot be read and the
    watchdog only keeps the heartbeat (nbclient's cell timeout still applies).
    """

    def __init__(self, pid_of, timeout: float, bar=None, poll: float = 2.0, busy: float = 0.02,
                 grace: float = 10.0):  # fmt: skip
        import threading

        self.pid_of, self.timeout, self.bar, self.poll = pid_of, float(timeout), bar, float(poll)
        self.busy, self.grace = float(busy), float(grace)
        self.cell_index: int | None = None
        self.cell_number = 0
        self.cell_started = time.monotonic()
        self.last_activity = time.monotonic()
        self.stalled: tuple[int, float] | None = None
        self._cpu: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fishlab-stall-watchdog", daemon=True)

    def start(self) -> StallWatchdog:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def activity(self) -> None:
        """Record an output (or any kernel message) now."""
        self.last_activity = time.monotonic()

    def cell_started_at(self, cell_index: int, number: int) -> None:
        self.cell_index, self.cell_number = cell_index, number
        self.cell_started = time.monotonic()
        self.activity()

    def check(self, now: float | None = None) -> bool:
        """One watchdog step; True when the kernel counts as stalled (and was signalled)."""
        import signal

        now = time.monotonic() if now is None else now
        pid = self.pid_of()
        cpu = _cpu_seconds(pid)
        if cpu is not None and self._cpu is not None and cpu - self._cpu > self.busy * self.poll:
            self.last_activity = now
        self._cpu = cpu
        if self.bar is not None:
            elapsed = now - self.cell_started
            self.bar.set_postfix_str(f"cell {self.cell_number}, {elapsed:.0f} s", refresh=True)
        if cpu is None or self.stalled is not None or self.cell_index is None:
            return False
        if now - self.last_activity < self.timeout:
            return False
        self.stalled = (self.cell_index, now - self.last_activity)
        os.kill(pid, signal.SIGINT)
        if self._stop.wait(self.grace):
            return True
        if _cpu_seconds(pid) is not None:  # the interrupted cell did not end: the kernel is stuck
            os.kill(pid, signal.SIGKILL)
        return True

    def _run(self) -> None:
        while not self._stop.wait(self.poll):
            self.check()


def _kernel_config(runtime: Path):
    """Kernel-manager settings: IPC transport (Unix sockets under ``runtime``), so a local kernel
    needs no TCP ports and ipykernel does not warn that its TCP traffic is unencrypted (the
    warning's own advice). Elsewhere than POSIX: nbclient's default (TCP)."""
    from traitlets.config import Config

    if os.name != "posix":
        return Config()
    return Config({"KernelManager": {"transport": "ipc", "ip": str(runtime / "kernel")}})


def reproduce(results: Path | None = None, only: list[str] | None = None, timeout: int = 1800,
              stall_timeout: float | None = None, fast: bool = False, keep_going: bool = False,
              publish: bool = True) -> Path:
    """Execute the notebooks (all, or those whose names contain one of ``only``) into ``results``.

    The notebooks run with the chosen robot and scaling (:func:`fishlab.scaling.choose_robot`:
    ``FISHLAB_ROBOT``, ``FISHLAB_SCALING``, else Table I), handed to their kernels as absolute
    paths and recorded per notebook for ``summary.md``. ``fast``: ``FISHLAB_FAST=1`` in the
    kernels (the tests' shortened horizons). ``keep_going``: a failing cell (on your robot, a
    claim that does not hold for it) does not stop the run: every notebook runs to its end,
    ``summary.md`` lists the failed cells, and :class:`FailedCellsError` is raised at the end.

    Shows one progress bar per notebook over its code cells (with the running cell and its
    elapsed time as a heartbeat). ``timeout`` (s) bounds each cell; ``stall_timeout`` (s, default
    :data:`STALL_TIMEOUT`) bounds how long the kernel may go without output and without using
    CPU (:class:`StallWatchdog`); a notebook that stalls, or whose kernel dies, runs once more
    from the start with a fresh kernel. With ``publish`` (default) a run that may stand for the
    reproduction then updates the README's results, ``docs/figures/`` and their record
    (:mod:`fishlab.publish`); any other run prints why it did not. Returns the path of
    ``summary.md``. Raises
    ``RuntimeError`` naming the notebook and cell that failed, or stalled twice; the partially
    executed notebook is still written for inspection.
    """
    stall = STALL_TIMEOUT if stall_timeout is None else float(stall_timeout)
    if not (math.isfinite(stall) and stall > 0):
        raise ValueError(f"reproduce: stall_timeout = {stall_timeout!r} s must be > 0")
    notebooks()  # a checkout's, or the error saying how to get them
    results = Path(results) if results else results_root()
    (results / "notebooks").mkdir(parents=True, exist_ok=True)
    (results / "tables").mkdir(parents=True, exist_ok=True)
    from fishlab.scaling import choose_robot

    choice = choose_robot()  # a bad FISHLAB_ROBOT / FISHLAB_SCALING fails here, before any notebook
    os.environ["FISHLAB_RESULTS"] = str(results.resolve())
    os.environ["FISHLAB_HEADLESS"] = "1"  # nobody presses buttons here: notebook 07 waits for its session
    given = {"FISHLAB_FAST": "1"} if fast else {}
    # your own robot (the notebooks' set-up cells): absolute paths, the kernels run in notebooks/
    given.update(choice.environment())
    saved = {name: os.environ.get(name) for name in given}
    os.environ.update(given)
    try:
        return _run_notebooks(results, only, timeout, stall, choice, fast, keep_going, publish)
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


class FailedCellsError(RuntimeError):
    """``reproduce(keep_going=True)``: cells failed (every notebook still ran to its end, and
    ``summary.md`` was written, listing them). ``failures``: ``[(notebook, cell number, error
    line)]``; ``summary``: the path of ``summary.md``."""

    def __init__(self, summary: Path, failures: list[tuple[str, int, str]]):
        self.summary, self.failures = summary, failures
        lines = [f"{name} cell {number}: {error}" for name, number, error in failures]
        super().__init__(f"{len(failures)} cell(s) failed (every notebook ran to its end; {summary} lists "
                         "them):\n" + "\n".join(lines))  # fmt: skip


def _failed_cells(nb, name: str, code_cells: list[int]) -> list[tuple[str, int, str]]:
    """``(notebook, cell number, "Error: message")`` of every cell with an error output."""
    out = []
    for index in code_cells:
        for o in nb.cells[index].get("outputs", []):
            if o.get("output_type") == "error":
                message = (o.get("evalue") or "").strip().splitlines()
                out.append((name, _number(code_cells, index),
                            f"{o.get('ename')}: {message[0] if message else '(no message)'}"))  # fmt: skip
    return out


def _run_notebooks(results: Path, only, timeout: int, stall: float, choice, fast: bool,
                   keep_going: bool = False, publish: bool = True) -> Path:  # fmt: skip
    import tempfile

    import nbformat
    from nbclient import NotebookClient
    from nbclient.exceptions import CellExecutionError, DeadKernelError
    from tqdm.auto import tqdm

    todo_all = notebooks()
    todo = [nb for nb in todo_all if not only or any(key in nb.name for key in only)]
    if not todo:
        raise RuntimeError(f"no notebook matches {only!r} in {NOTEBOOK_DIR}")
    (results / pub.RUN_FILE).unlink(missing_ok=True)  # a failed run leaves no record of success
    inputs = fingerprint(input_files("results")) if CHECKOUT is not None else None
    timings: dict[str, float] = {}
    failures: list[tuple[str, int, str]] = []
    for number, path in enumerate(todo, start=1):
        start = time.perf_counter()
        for attempt in (1, 2):
            nb = nbformat.read(path, as_version=4)
            code_cells = [i for i, c in enumerate(nb.cells) if c.cell_type == "code" and c.source.strip()]
            bar = tqdm(total=len(code_cells), desc=f"[{number}/{len(todo)}] {path.name}", unit="cell")
            with tempfile.TemporaryDirectory(prefix="fishlab-kernel-") as runtime:
                client = NotebookClient(
                    nb,
                    config=_kernel_config(Path(runtime)),
                    timeout=timeout,
                    kernel_name="python3",
                    resources={"metadata": {"path": str(NOTEBOOK_DIR)}},
                    allow_errors=keep_going,
                )
                watchdog = StallWatchdog(lambda c=client: _kernel_pid(c), stall, bar=bar)
                client.on_cell_start = _on_cell_start(watchdog, code_cells)
                client.on_cell_executed = lambda cell, cell_index, execute_reply, b=bar: b.update(1)
                _count_messages(client, watchdog)
                watchdog.start()
                try:
                    # the kernel gets its own stdin: an inherited invalid one can deadlock Popen
                    # (jupyter_client.launcher), e.g. when reproduce runs detached without a terminal
                    client.execute(stdin=subprocess.DEVNULL)
                    if watchdog.stalled is not None:  # keep_going: the interrupted cell is an error output
                        raise CellExecutionError("", "stalled", "")
                    break
                except (CellExecutionError, DeadKernelError) as exc:
                    if watchdog.stalled is not None:
                        index, quiet = watchdog.stalled
                        what = (f"stalled in cell {_number(code_cells, index)} (notebook cell index "
                                f"{index}): no output and no kernel CPU use for {quiet:.0f} s (stall "
                                f"timeout {stall:g} s)")  # fmt: skip
                        if attempt == 1:
                            # seen with ipykernel 7: kernel and client both idle, a message lost between
                            # them; the notebook runs again from the start with a fresh kernel
                            bar.write(f"{path.name}: {what}; running it again with a fresh kernel")
                            continue
                        nbformat.write(nb, results / "notebooks" / path.name)
                        raise RuntimeError(f"{path.name}: {what}, on both attempts") from None
                    if isinstance(exc, CellExecutionError):
                        nbformat.write(nb, results / "notebooks" / path.name)
                        raise RuntimeError(f"{path.name} failed:\n{exc}") from None
                    # the kernel process itself died (not a failing cell)
                    if attempt == 2:
                        raise RuntimeError(f"{path.name}: the kernel died twice ({exc})") from None
                    bar.write(f"{path.name}: the kernel died ({exc}); starting it again")
                finally:
                    watchdog.stop()
                    bar.close()
        timings[path.name] = time.perf_counter() - start
        nbformat.write(nb, results / "notebooks" / path.name)
        record_provenance(results, path.stem, choice, fast)
        if keep_going:
            failed = _failed_cells(nb, path.name, code_cells)
            failures += failed
            for name, cell, error in failed:
                tqdm.write(f"{name}: cell {cell} failed: {error} (going on)")
    summary = write_summary(results, timings, choice, failures)
    if failures:
        raise FailedCellsError(summary, failures)  # a run with failed cells is never published
    pub.write_run_record(results, [p.name for p in todo], inputs)
    if publish:
        try:
            written = pub.publish(results)
            print(f"published {len(written)} files: README.md's results blocks, {pub.FIGURE_DIR}/, "
                  f"{pub.MANIFEST}")
        except pub.PublishRefusedError as exc:
            print(exc)
    return summary


def _number(code_cells: list[int], cell_index: int) -> int:
    """1-based number of a code cell among the notebook's code cells (as a reader counts them)."""
    return code_cells.index(cell_index) + 1 if cell_index in code_cells else 0


def _on_cell_start(watchdog: StallWatchdog, code_cells: list[int]):
    def hook(cell, cell_index):
        if cell_index in code_cells:
            watchdog.cell_started_at(cell_index, _number(code_cells, cell_index))

    return hook


def _kernel_pid(client) -> int | None:
    process = getattr(getattr(getattr(client, "km", None), "provisioner", None), "process", None)
    return getattr(process, "pid", None)


def _count_messages(client, watchdog: StallWatchdog) -> None:
    """Every iopub message the client processes counts as kernel activity."""
    process = client.process_message

    def counted(*args, **kwargs):
        watchdog.activity()
        return process(*args, **kwargs)

    client.process_message = counted
