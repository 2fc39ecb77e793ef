"""The one build step pyproject.toml cannot say: copy the shipped skills/, devices/ and trees/ into the
built package as ``bt_lab/_shipped/`` (package data), so a wheel works anywhere (``bt_lab/shipped.py``).

The folders stay at the top of the repository and nothing is committed twice. An editable install
skips the copy: there ``bt_lab.shipped`` finds the checkout's own folders.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
SHIPPED = ("skills", "devices", "trees")  # as bt_lab.shipped.SHIPPED
SKIP = shutil.ignore_patterns("__pycache__", "*.pyc", "build", ".*")


class BuildPyWithShipped(build_py):
    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return
        target = Path(self.build_lib) / "bt_lab" / "_shipped"
        for name in SHIPPED:
            if (target / name).exists():
                shutil.rmtree(target / name)
            shutil.copytree(ROOT / name, target / name, ignore=SKIP)


setup(cmdclass={"build_py": BuildPyWithShipped})
