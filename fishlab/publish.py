"""The README's results and figures come from the computation: what ``fishlab reproduce`` publishes.

The notebooks save the README's blocks under ``<results>/readme/<name>.md``
(:func:`fishlab.viz.tables.save_readme_block`) and their figures under ``<results>/figures/``.
After a run that may stand for the reproduction (:func:`refusal`: every notebook, full mode,
Table I's robot with its shipped scaling, the standard claims map, code and data unchanged since
the run started), :func:`publish`

* copies each block between ``README.md``'s markers ``<!-- results: <name> -->`` and
  ``<!-- /results -->`` (:func:`fill_blocks`);
* copies the README's figures (:data:`README_FIGURES`) to ``docs/figures/``;
* writes the record ``docs/results/manifest.json``: the fingerprint of the inputs that made them
  (:func:`fishlab.config.input_files` ``("results")``: ``fishlab/**/*.py``, ``data/``, the
  notebooks' sources) with every input's digest, the sha256 of every block and of every figure
  file, the run's settings and the library versions (PNG bytes differ between matplotlib
  versions; the record says which one drew them).

:func:`check_record` compares a checkout with its record without running anything, so a fresh
clone checks it in seconds and always the same way (``tests/test_readme_record.py``): the README's
blocks and the committed figures must be the recorded ones, and the recorded fingerprint must be
that of the current code and data.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
from pathlib import Path

from fishlab.config import CHECKOUT, data_path, fingerprint, input_digests, input_files

__all__ = [
    "BLOCK_PATTERN",
    "MANIFEST",
    "README_FIGURES",
    "REGENERATE",
    "RUN_FILE",
    "PublishRefusedError",
    "check_blocks",
    "check_figures",
    "check_inputs",
    "check_record",
    "check_run",
    "fill_blocks",
    "publish",
    "read_run_record",
    "readme_blocks",
    "refusal",
    "run_settings",
    "write_run_record",
]

#: The figures the README shows, as saved by the notebooks (``<results>/figures/<name>.png``).
README_FIGURES = (
    "fig01_robot_geometry", "fig02_dual_loop", "fig03_setup", "fig04_trajectories", "fig05_position_error",
    "fig06_angle_error", "fig07_error_scores", "fig08_effort", "nb08_variant_trials",
    "nb08_yaw_ratio_vs_inertia", "nb09_claims_map",
)  # fmt: skip
#: The record, relative to the checkout.
MANIFEST = Path("docs") / "results" / "manifest.json"
#: Where the README's figures go, relative to the checkout.
FIGURE_DIR = Path("docs") / "figures"
#: The run's own record, in the results folder (written by ``fishlab reproduce`` when it succeeds).
RUN_FILE = "run.json"
#: A generated block of the README: ``<!-- results: name -->``, the block, ``<!-- /results -->``.
BLOCK_PATTERN = re.compile(r"<!-- results: ([a-z0-9_]+) -->\n(.*?)\n?<!-- /results -->", re.DOTALL)
#: What to run when the record and the checkout disagree.
REGENERATE = ("run `fishlab reproduce` (full mode, Table I's robot) to "
              "regenerate README.md's results blocks, docs/figures/ and docs/results/manifest.json, "
              "then commit all three")  # fmt: skip


class PublishRefusedError(RuntimeError):
    """A run that may not stand for the reproduction (the message says why)."""


# --- the run --------------------------------------------------------------------------------------
def run_settings() -> dict:
    """The settings of this process that change what the notebooks compute: fast mode, the robot and
    scaling files (``FISHLAB_ROBOT``, ``FISHLAB_SCALING``, None: the shipped ones) and the claims
    map's grid (``FISHLAB_CLAIMS_MAP``, default ``"standard"``). A robot or scaling variable that
    names the shipped file counts as unset."""
    import fishlab

    def own(variable: str, shipped: str) -> str | None:
        value = os.environ.get(variable) or None
        return None if value is None or Path(value).resolve() == data_path(shipped).resolve() else value

    return {
        "fast": fishlab.fast_mode(),
        "robot": own("FISHLAB_ROBOT", "robot.toml"),
        "scaling": own("FISHLAB_SCALING", "scaling.toml"),
        "claims_map": os.environ.get("FISHLAB_CLAIMS_MAP") or "standard",
    }


def write_run_record(results: Path, notebooks: list[str], inputs_fingerprint: str | None) -> Path:
    """Write ``<results>/run.json`` after a successful run: the notebooks run (file names), the
    fingerprint of the inputs when the run started (None outside a checkout) and
    :func:`run_settings`."""
    path = Path(results) / RUN_FILE
    record = {"notebooks": list(notebooks), "fingerprint": inputs_fingerprint, "settings": run_settings()}
    path.write_text(json.dumps(record, indent=1) + "\n")
    return path


def read_run_record(results: Path) -> dict | None:
    """``<results>/run.json`` (:func:`write_run_record`), or None when there is none."""
    path = Path(results) / RUN_FILE
    return json.loads(path.read_text()) if path.is_file() else None


def refusal(results: Path, root: Path | None = None, draft: bool = False) -> str | None:
    """Why the run in ``results`` may not be published into the checkout ``root`` (default
    :data:`fishlab.config.CHECKOUT`), or None when it may.

    Refused: no checkout; no successful run (no ``run.json``); a run of only some of the checkout's
    notebooks or a ``FISHLAB_FAST`` run (both accepted with ``draft``, for developing this
    machinery: the record then says so, and the tests fail until a full run); another robot or
    scaling file; another claims-map grid; code, data or notebooks changed since the run started.
    """
    root = _root(root)
    if root is None:
        return "fishlab runs from an installed package, not a checkout: there is no README to update"
    run = read_run_record(results)
    if run is None:
        return f"no finished `fishlab reproduce` run in {results} (no {RUN_FILE})"
    every = sorted(p.name for p in (root / "notebooks").glob("[0-9][0-9]_*.ipynb"))
    if sorted(run["notebooks"]) != every and not draft:
        return f"the run executed {len(run['notebooks'])} of the checkout's {len(every)} notebooks"
    settings = run["settings"]
    if settings["fast"] and not draft:
        return "a FISHLAB_FAST run (shortened horizons) does not stand for the reproduction"
    if settings["robot"] or settings["scaling"]:
        return (f"the run used another robot or scaling (FISHLAB_ROBOT={settings['robot']}, "
                f"FISHLAB_SCALING={settings['scaling']}); the README reports Table I's robot")  # fmt: skip
    if settings["claims_map"] != "standard":
        return f"the run used the claims map grid {settings['claims_map']!r}, the README reports 'standard'"
    now = fingerprint(input_files("results", root))
    if run["fingerprint"] != now:
        return ("code, data or notebooks changed since the run started: its results are not those of "
                "this checkout")
    return None


# --- README blocks ----------------------------------------------------------------------------------
def readme_blocks(text: str) -> dict[str, str]:
    """``{name: content}`` of the generated blocks of a README (:data:`BLOCK_PATTERN`). Raises
    ``ValueError`` for a name used twice or a marker without its end."""
    found: dict[str, str] = {}
    for match in BLOCK_PATTERN.finditer(text):
        name = match.group(1)
        if name in found:
            raise ValueError(f"README: the results block {name!r} appears twice")
        found[name] = match.group(2).strip()
    opened = re.findall(r"<!-- results: ([a-z0-9_]+) -->", text)
    unclosed = [n for n in opened if n not in found]
    if unclosed or len(opened) != len(found):
        raise ValueError(f"README: results block(s) without their end marker <!-- /results -->: {unclosed}")
    return found


def fill_blocks(text: str, blocks: dict[str, str]) -> str:
    """``text`` with each block's content replaced by ``blocks[name]``. Raises ``ValueError``
    naming the blocks the README has and ``blocks`` does not."""
    names = readme_blocks(text)
    missing = sorted(set(names) - set(blocks))
    if missing:
        raise ValueError(f"no generated content for the README block(s) {missing} (no notebook saved them)")
    return BLOCK_PATTERN.sub(
        lambda m: f"<!-- results: {m.group(1)} -->\n{blocks[m.group(1)].strip()}\n<!-- /results -->", text)


def _sha256(data: bytes | str) -> str:
    return hashlib.sha256(data.encode() if isinstance(data, str) else data).hexdigest()


def _versions() -> dict[str, str]:
    import platform
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for name in ("numpy", "scipy", "numba", "matplotlib"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


def _root(root: Path | None) -> Path | None:
    return Path(root).resolve() if root is not None else CHECKOUT


def publish(results: Path, root: Path | None = None, draft: bool = False) -> list[Path]:
    """Publish the run in ``results`` into the checkout ``root`` (default
    :data:`fishlab.config.CHECKOUT`): README blocks, figures, record (module docstring).

    Raises :class:`PublishRefusedError` with :func:`refusal`'s reason, and ``ValueError`` when a README
    block or a figure is missing from the run. Returns the paths written.
    """
    results = Path(results)
    reason = refusal(results, root, draft)
    if reason is not None:
        raise PublishRefusedError(f"README.md and docs/ not updated: {reason}")
    root = _root(root)
    blocks = {p.stem: p.read_text() for p in sorted((results / "readme").glob("*.md"))}
    figures = {name: results / "figures" / f"{name}.png" for name in README_FIGURES}
    absent = [str(p) for p in figures.values() if not p.is_file()]
    if absent:
        raise ValueError(f"the run saved no figure {absent}")
    readme = root / "README.md"
    text = fill_blocks(readme.read_text(), blocks)
    folder = root / FIGURE_DIR
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for stale in sorted(folder.glob("*.png")):
        if stale.stem not in figures:
            stale.unlink()
    for source in figures.values():
        shutil.copyfile(source, folder / source.name)
        written.append(folder / source.name)
    readme.write_text(text)
    written.append(readme)
    run = read_run_record(results)
    files = input_files("results", root)
    record = {
        "command": "fishlab reproduce",
        "settings": run["settings"],
        "notebooks": sorted(run["notebooks"]),
        "fingerprint": fingerprint(files),
        "inputs": input_digests(files),
        "blocks": {name: _sha256(content) for name, content in readme_blocks(text).items()},
        "figures": {f"{name}.png": _sha256((folder / f"{name}.png").read_bytes()) for name in figures},
        "versions": _versions(),
    }
    manifest = root / MANIFEST
    manifest.parent.mkdir(parents=True, exist_ok=True)
    manifest.write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
    written.append(manifest)
    return written


# --- checking a checkout against its record ---------------------------------------------------------------
def _record(root: Path) -> dict:
    path = root / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(f"{MANIFEST} is missing: {REGENERATE}")
    return json.loads(path.read_text())


def check_blocks(root: Path | None = None) -> list[str]:
    """Problems of the README's blocks against the record (empty: none): a block edited by hand
    or stale, a block missing, or one the record does not know."""
    root = _root(root)
    record = _record(root)
    blocks = readme_blocks((root / "README.md").read_text())
    problems = [f"README.md: the results block {n!r} is not the generated one"
                for n, content in blocks.items()
                if n in record["blocks"] and record["blocks"][n] != _sha256(content)]  # fmt: skip
    problems += [f"README.md has no results block {n!r}" for n in record["blocks"] if n not in blocks]
    problems += [f"README.md: the results block {n!r} is not in the record" for n in blocks
                 if n not in record["blocks"]]  # fmt: skip
    return problems


def check_figures(root: Path | None = None) -> list[str]:
    """Problems of ``docs/figures/`` against the record (empty: none): a figure changed, missing,
    or not in the record, and README images under ``docs/figures/`` that the record lacks."""
    root = _root(root)
    record = _record(root)["figures"]
    folder = root / FIGURE_DIR
    present = {p.name: _sha256(p.read_bytes()) for p in sorted(folder.glob("*.png"))}
    problems = [f"{FIGURE_DIR / n}: not the recorded figure" for n, h in present.items()
                if n in record and record[n] != h]  # fmt: skip
    problems += [f"{FIGURE_DIR / n}: missing" for n in record if n not in present]
    problems += [f"{FIGURE_DIR / n}: not in the record" for n in present if n not in record]
    shown = re.findall(r"\(docs/figures/([^)\s]+)\)", (root / "README.md").read_text())
    problems += [f"README.md shows docs/figures/{n}, which the record lacks"
                 for n in shown if n not in record]  # fmt: skip
    return problems


def check_inputs(root: Path | None = None) -> list[str]:
    """Problems of the record's fingerprint against the checkout's code and data (empty: none),
    naming every input changed, added or removed since the record was made."""
    root = _root(root)
    record = _record(root)
    files = input_files("results", root)
    if fingerprint(files) == record["fingerprint"]:
        return []
    now, then = input_digests(files), record["inputs"]
    changed = [n for n in now if n in then and now[n] != then[n]]
    added = [n for n in now if n not in then]
    removed = [n for n in then if n not in now]
    parts = [f"{what}: {', '.join(names)}" for what, names in (("changed", changed), ("added", added),
                                                                ("removed", removed)) if names]  # fmt: skip
    return ["the README's results and figures were made from other code and data ("
            + "; ".join(parts or ["the same files in another order"]) + ")"]


def check_run(root: Path | None = None) -> list[str]:
    """Problems of the recorded run (empty: none): a fast-mode run, a run of only some notebooks,
    another robot or scaling, another claims-map grid."""
    root = _root(root)
    record = _record(root)
    settings = record["settings"]
    problems = []
    every = sorted(p.name for p in (root / "notebooks").glob("[0-9][0-9]_*.ipynb"))
    missing = [n for n in every if n not in record["notebooks"]]
    if missing:
        problems.append(f"the README's results come from a run without the notebooks {missing}")
    if settings["fast"]:
        problems.append("the README's results come from a FISHLAB_FAST run (shortened horizons)")
    if settings["robot"] or settings["scaling"]:
        problems.append("the README's results come from another robot or scaling than Table I's")
    if settings["claims_map"] != "standard":
        problems.append(f"the README's claims map is the {settings['claims_map']!r} grid, "
                        "not the standard one")
    return problems


def check_record(root: Path | None = None) -> list[str]:
    """Every problem of :func:`check_blocks`, :func:`check_figures`, :func:`check_inputs` and
    :func:`check_run` (empty: the README's results and figures are those of this code and data)."""
    return check_blocks(root) + check_figures(root) + check_inputs(root) + check_run(root)
