"""Build step of ``pip install -e .``: the robot's C firmware core as a shared library.

``firmware/core/fishcore.c`` is compiled into ``fishlab/hardware/_native/fishcore*.so``, a plain
C library that :mod:`fishlab.hardware.firmware` loads with ctypes (no Python C API; the folder
has no ``__init__.py``, so module scans such as ``pkgutil.walk_packages`` do not try to import
it). Without a
working C compiler the install goes on with one line of notice, and the robot emulator uses
the Python firmware model instead. Everything else is in pyproject.toml.
"""

import os
import shutil
import sysconfig

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

FALLBACK = "the robot emulator will use the Python firmware model"


class OptionalCBuild(build_ext):
    """build_ext that never fails the install: one line when the C core cannot be compiled."""

    _noticed = False

    def _notice(self, exc):
        if OptionalCBuild._noticed:
            return
        OptionalCBuild._noticed = True
        cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
        if os.environ.get("CC"):
            cc = os.environ["CC"].split()[0]
        if shutil.which(cc) is None:
            print(f"fishlab: no C compiler found; {FALLBACK}")
        else:
            reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            print(f"fishlab: building the C firmware core failed ({reason}); {FALLBACK}")

    def run(self):
        if self.inplace:  # the library's folder has no __init__.py: create it for the copy
            for ext in self.extensions:
                os.makedirs(os.path.dirname(self.get_ext_fullpath(ext.name)) or ".", exist_ok=True)
        try:
            super().run()
        except Exception as exc:  # no compiler at all (DistutilsPlatformError, CompileError, OSError ...)
            self._notice(exc)

    def build_extension(self, ext):
        try:
            super().build_extension(ext)
        except Exception as exc:
            self._notice(exc)

    def get_export_symbols(self, ext):
        return []  # a plain C library: no PyInit_ symbol


setup(
    ext_modules=[
        Extension(
            "fishlab.hardware._native.fishcore",
            sources=["firmware/core/fishcore.c"],
            depends=["firmware/core/fishcore.h"],
            include_dirs=["firmware/core"],
            extra_compile_args=["-std=c99"],
            libraries=["m"],
        )
    ],
    cmdclass={"build_ext": OptionalCBuild},
)
