"""fishlab: trajectory tracking control of a rowing pectoral fin-actuated robotic fish.

The package is layered; each layer imports only from the layers above it in this list (a test
of the import graph, ``tests/test_layout.py``, checks it):

1. **core** — :mod:`~fishlab.config` (the strict TOML reader), :mod:`~fishlab.angles`,
   :mod:`~fishlab.params` (Table I, fin beats), :mod:`~fishlab.fins` (eq. 9, 11-13),
   :mod:`~fishlab.model` (plant eq. 7, averaged model eq. 10), :mod:`~fishlab.reference`,
   :mod:`~fishlab.metrics`, :mod:`~fishlab.settings` (the experiment's settings),
   :mod:`~fishlab.calibration` (the camera file), :mod:`~fishlab.sessionlog` (the log format);
2. **derivations and models** — :mod:`fishlab.symbolic`, :mod:`fishlab.scaling`,
   :mod:`fishlab.identification`;
3. **control** — :mod:`fishlab.control`;
4. **hardware** — :mod:`fishlab.hardware` (vision, camera, link, emulator, live session);
5. **experiment** — :mod:`fishlab.experiment` (trials, claims, studies);
6. **presentation** — :mod:`fishlab.viz`;
7. **applications** — :mod:`fishlab.cli` (the ``fishlab`` command), :mod:`fishlab.reproduce`,
   :mod:`fishlab.publish` (the README's results and figures from the computation) and
   every subpackage's command line (``X/cli.py``, ``X/__main__.py``, ``python -m fishlab.X``).

Short public paths: ``fishlab.sim``, ``fishlab.vision``, ``fishlab.link``, ``fishlab.live``,
``fishlab.emulator``, ``fishlab.camera``, ``fishlab.observer``, ``fishlab.identify``, ...
import the same module objects as their homes in the subpackages (:data:`ALIASES`).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import os
import sys

__all__ = ["ALIASES", "__version__", "fast_mode"]
__version__ = "0.2.0"

#: Public short import paths -> the module that holds the code. ``import fishlab.sim`` gives
#: the module object ``fishlab.experiment.simulation`` itself (monkeypatching either is the same).
ALIASES: dict[str, str] = {
    "fishlab.sim": "fishlab.experiment.simulation",
    "fishlab.vision": "fishlab.hardware.vision",
    "fishlab.link": "fishlab.hardware.link",
    "fishlab.camera": "fishlab.hardware.camera",
    "fishlab.emulator": "fishlab.hardware.emulator",
    "fishlab.firmware": "fishlab.hardware.firmware",
    "fishlab.live": "fishlab.hardware.live",
    "fishlab.observer": "fishlab.identification.observer",
    "fishlab.identify": "fishlab.identification.identify",
    "fishlab.derivation": "fishlab.symbolic.fin_forces",
    "fishlab.results": "fishlab.experiment.claims",
    "fishlab.yaw": "fishlab.experiment.yaw",
    "fishlab.sweep": "fishlab.experiment.sweep",
    "fishlab.plotting": "fishlab.viz.style",
    "fishlab.figures": "fishlab.viz.figures",
    "fishlab.drawings": "fishlab.viz.drawings",
}


class _AliasImporter(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Resolves :data:`ALIASES`: the alias name is bound to the target module object."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname in ALIASES:
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def __init__(self):
        self._own_specs = {}

    def create_module(self, spec):
        module = importlib.import_module(ALIASES[spec.name])
        self._own_specs[spec.name] = module.__spec__
        return module

    def exec_module(self, module):
        # the import system stamped the alias spec on the real module; give it back its own
        for alias, target in ALIASES.items():
            if target == module.__name__ and alias in self._own_specs:
                module.__spec__ = self._own_specs.pop(alias)


if not any(isinstance(f, _AliasImporter) for f in sys.meta_path):
    sys.meta_path.append(_AliasImporter())


def fast_mode() -> bool:
    """True when ``FISHLAB_FAST=1``: notebooks shorten horizons (used under nbval)."""
    return os.environ.get("FISHLAB_FAST", "0") not in ("", "0", "false", "False")
