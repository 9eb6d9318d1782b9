"""Repository-level pytest set-up, shared by the unit tests and nbval's notebook runs.

Notebook kernels inherit this process's environment: FISHLAB_FAST=1 shortens their horizons
(the full run is ``fishlab reproduce``), and their figures go to a scratch folder so a test run
never overwrites the results of ``fishlab reproduce``.
"""

import os
import tempfile

os.environ.setdefault("FISHLAB_FAST", "1")
os.environ.setdefault("FISHLAB_RESULTS", os.path.join(tempfile.gettempdir(), "fishlab-test-results"))
