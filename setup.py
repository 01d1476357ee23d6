"""Build hook: ship the top-level ``datasets/*.toml`` and ``baselines/*.toml`` in the wheel.

All metadata is in ``pyproject.toml``. The top-level folders stay the source of truth;
at build time their TOML files are copied into the build's ``rsobench/_shipped/<kind>/``
(never into the source tree), where :mod:`rsobench.config` reads them with
``importlib.resources``. An editable install reads the top-level folders directly.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
SHIPPED = ("datasets", "baselines")


class build_py_with_shipped(build_py):
    """``build_py`` that also copies the shipped TOML files into ``rsobench/_shipped/``."""

    def _shipped(self):
        """(source, target) pairs of the files to ship; none in an editable install."""
        if getattr(self, "editable_mode", False):
            return []
        return [(source, Path(self.build_lib, "rsobench", "_shipped", kind, source.name))
                for kind in SHIPPED for source in sorted((ROOT / kind).glob("*.toml"))]

    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return
        # no stale copies of files removed since an earlier build
        shutil.rmtree(Path(self.build_lib, "rsobench", "_shipped"), ignore_errors=True)
        for source, target in self._shipped():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(source, target)

    def get_outputs(self, include_bytecode=True):
        return [*super().get_outputs(include_bytecode), *(str(target) for _, target in self._shipped())]


setup(cmdclass={"build_py": build_py_with_shipped})
