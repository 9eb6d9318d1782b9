"""Repository-level pytest set-up, shared by the unit tests and nbval's notebook runs.

Notebook kernels inherit this process's environment: FISHLAB_FAST=1 shortens their horizons
(the full run is ``fishlab reproduce``), and their figures go to a scratch folder so a test run
never overwrites the results of ``fishlab reproduce``.
"""

import os
import tempfile

import pytest

os.environ.setdefault("FISHLAB_FAST", "1")
os.environ.setdefault("FISHLAB_RESULTS", os.path.join(tempfile.gettempdir(), "fishlab-test-results"))


# --- derivations read as derivations -------------------------------------------------------------------
#: Notebooks whose outputs are derivation steps: none may render as a bare True/False (an
#: ``sp.Eq(Symbol, Matrix)`` evaluates to False, and a reader takes it for a failed check).
DERIVATION_NOTEBOOKS = ("01_averaged_fin_forces.ipynb", "04_backstepping.ipynb")


def bare_booleans(outputs) -> list[str]:
    """The ``text/plain`` of every displayed or returned output that is just ``True`` or ``False``."""
    found = []
    for out in outputs or ():
        if out.get("output_type") in ("display_data", "execute_result"):
            text = (out.get("data") or {}).get("text/plain")
            if isinstance(text, str) and text.strip() in ("True", "False"):
                found.append(text.strip())
    return found


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item):
    """nbval's run of a derivation notebook: a cell whose output is a bare True/False fails."""
    result = yield
    path = getattr(getattr(item, "parent", None), "path", None)
    if path is not None and path.name in DERIVATION_NOTEBOOKS:
        bare = bare_booleans(getattr(item, "test_outputs", None))
        if bare:
            source = getattr(getattr(item, "cell", None), "source", "")
            raise AssertionError(f"{path.name}: a derivation step renders as {bare[0]!r} (display it "
                                 f"with sp.Eq(..., evaluate=False)); cell:\n{source}")  # fmt: skip
    return result
