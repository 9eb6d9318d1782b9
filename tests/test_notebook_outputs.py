"""Derivation steps read as derivations: no output of notebooks 01 and 04 is a bare True/False.

The check runs inside nbval's run of the notebooks (the repository's conftest.py,
``pytest_runtest_call``); here its scanner, the notebooks' displays, and the hook itself on a
one-cell notebook.
"""

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest

ROOT = Path(__file__).resolve().parent.parent


def _root_conftest():
    spec = importlib.util.spec_from_file_location("fishlab_repository_conftest", ROOT / "conftest.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_scanner_finds_bare_booleans_only():
    scan = _root_conftest().bare_booleans
    assert scan([{"output_type": "display_data", "data": {"text/plain": "False"}}]) == ["False"]
    assert scan([{"output_type": "execute_result", "data": {"text/plain": "True\n"}}]) == ["True"]
    fine = [{"output_type": "display_data", "data": {"text/plain": "Eq(x, 1)", "text/latex": "$x = 1$"}},
            {"output_type": "stream", "name": "stdout", "text": "True\n"},  # printed, not a result
            {"output_type": "execute_result", "data": {"text/plain": "Matrix([[True]])"}}]  # fmt: skip
    assert scan(fine) == []


def test_every_displayed_equation_of_the_derivation_notebooks_is_unevaluated():
    """``sp.Eq(Symbol, Matrix)`` is False: every sp.Eq the notebooks show keeps its two sides."""
    for name in _root_conftest().DERIVATION_NOTEBOOKS:
        nb = nbformat.read(ROOT / "notebooks" / name, as_version=4)
        for cell in nb.cells:
            if cell.cell_type != "code":
                continue
            for line in cell.source.splitlines():
                if "display(" in line and "sp.Eq(" in line:
                    assert len(re.findall(r"sp\.Eq\(", line)) == line.count("evaluate=False"), (name, line)


def test_nbval_fails_a_derivation_cell_that_shows_a_bare_boolean(tmp_path):
    """The hook itself: nbval runs a notebook named like 04 whose one cell shows False."""
    pytest.importorskip("nbval")
    source = "import sympy as sp\nsp.Eq(sp.Symbol('x'), sp.Matrix([1, 2]))"
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(source)])
    path = tmp_path / "04_backstepping.ipynb"
    nbformat.write(nb, path)
    command = [sys.executable, "-m", "pytest", "-p", "conftest", "--nbval-lax", "-p", "no:randomly", "-q",
               "-p", "no:cacheprovider", "--rootdir", str(tmp_path), str(path)]
    proc = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "a derivation step renders as 'False'" in proc.stdout, proc.stdout
