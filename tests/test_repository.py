"""Repository hygiene: dependency lists agree, notebooks are stripped, ruff is clean."""

import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import nbformat
import pytest

ROOT = Path(__file__).resolve().parent.parent


def _pyproject_requirements() -> set[str]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = set(project["dependencies"])
    for extra in project["optional-dependencies"].values():
        reqs |= set(extra)
    return reqs


def _environment_requirements() -> set[str]:
    reqs, in_pip = set(), False
    for line in (ROOT / "environment.yml").read_text().splitlines():
        stripped = line.strip()
        if stripped == "- pip:":
            in_pip = True
            continue
        if in_pip and stripped.startswith("- ") and stripped != "- -e .":
            reqs.add(stripped[2:].strip())
    return reqs


def test_environment_yml_matches_pyproject():
    assert _environment_requirements() == _pyproject_requirements()


# The packages whose releases have broken, or can break, the README's two commands: each is bounded
# above (at its next major release, or next minor for 0.x), so a fresh clone installs what was tested.
BOUNDED = ("jupyterlab", "ipywidgets", "ipykernel", "playwright", "nbval", "numba", "dask", "distributed",
           "nbclient", "nbformat", "pytest", "numpy", "ruff")  # fmt: skip


def test_fragile_dependencies_have_an_upper_bound():
    by_name = {re.match(r"[A-Za-z0-9_.-]+", req).group(0).lower(): req for req in _pyproject_requirements()}
    for name in BOUNDED:
        assert name in by_name, f"pyproject.toml: {name} is not a dependency any more; update BOUNDED"
        assert re.search(r"<[0-9]", by_name[name]), f"pyproject.toml: {by_name[name]!r} has no upper bound"


def test_wheel_package_list_covers_every_folder():
    """pyproject's explicit package list (it also maps data/ to fishlab.data) misses no folder."""
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    folders = {
        ".".join(init.parent.relative_to(ROOT).parts) for init in (ROOT / "fishlab").rglob("__init__.py")
    }
    assert listed == folders | {"fishlab.data"}


def test_ci_checks_the_wheel():
    assert "bash .ci/wheel-check" in (ROOT / ".ci" / "run").read_text()


def test_notebooks_are_committed_without_outputs():
    notebooks = sorted((ROOT / "notebooks").glob("*.ipynb"))
    for path in notebooks:
        nb = nbformat.read(path, as_version=4)
        for cell in nb.cells:
            if cell.cell_type == "code":
                assert cell.outputs == [], f"{path.name}: outputs committed (run nbstripout)"
                assert cell.execution_count is None, f"{path.name}: execution count committed"


def test_notebooks_start_with_title_and_style():
    for path in sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb")):
        nb = nbformat.read(path, as_version=4)
        assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.lstrip().startswith("#"), path.name
        assert "use_style()" in nb.cells[1].source, f"{path.name}: second cell must call use_style()"


@pytest.mark.skipif(shutil.which("ruff") is None, reason="ruff is installed by the dev extra")
def test_ruff_clean():
    result = subprocess.run(["ruff", "check", "."], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    return [line.strip() for line in text.splitlines() if line.strip().startswith("python -m pip install")]


def test_readme_has_exactly_two_commands_and_ci_runs_the_test_one():
    commands = _readme_commands()
    assert len(commands) == 2, commands
    setup_and_reproduce, setup_and_test = commands
    assert setup_and_reproduce.endswith("fishlab reproduce")
    assert setup_and_test.endswith("python -m pytest")
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert setup_and_test in ci


def _tracked_text_files():
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    for name in out.splitlines():
        path = ROOT / name
        if path.suffix in {".py", ".toml", ".md", ".ipynb", ".cfg", ".yml", ".yaml", ".c", ".h", ".txt", ""}:
            if path.is_file():
                yield path


def test_no_reference_outside_the_repository():
    """The repository cites only itself: no brief outside it, no issue tracker numbers."""
    import re

    bad = re.compile(r"(?-i:DESIGN\.md)|\.\./shared|\bissues? #?\d+\b|#\d{1,4}\b(?!\w)", re.IGNORECASE)
    allowed = re.compile(r"#[0-9a-fA-F]{6}\b")  # colours
    for path in _tracked_text_files():
        if path.name == "test_repository.py":
            continue
        for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            for match in bad.finditer(allowed.sub("", line)):
                raise AssertionError(f"{path.relative_to(ROOT)}:{number}: {match.group(0)!r} points outside")


def test_cited_design_decisions_exist():
    import re

    record = (ROOT / "docs" / "design.md").read_text()
    decisions = {int(m) for m in re.findall(r"^(\d+)\. \*\*", record, flags=re.MULTILINE)}
    assert decisions == set(range(1, max(decisions) + 1)), decisions
    for path in _tracked_text_files():
        for m in re.finditer(r"docs/design\.md,? decisions? (\d+)", path.read_text(errors="replace")):
            assert int(m.group(1)) in decisions, f"{path.relative_to(ROOT)} cites decision {m.group(1)}"
