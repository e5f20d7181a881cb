"""Package discovery (the rest of the configuration is in pyproject.toml).

setuptools' pyproject ``packages.find`` cannot also add ``models/`` as ``skinoptics.models``, so the list is built
here: every package under ``skinoptics/`` (found, never hand-kept) plus the phantom folder.
"""

from setuptools import find_packages, setup

setup(packages=find_packages(include=["skinoptics", "skinoptics.*"]) + ["skinoptics.models"])
