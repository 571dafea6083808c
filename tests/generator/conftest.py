"""Shared demonstrations and fitted primitives for the generator tests."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

# pyproject puts tests/ on sys.path, where this directory is a namespace package called
# "generator" that shadows the real one unless the project root comes first (it does under
# ``python -m pytest``, not under the bare ``pytest`` script).
_ROOT = str(Path(__file__).resolve().parents[2])
_HERE = str(Path(__file__).resolve().parent)  # for ``import dmp_testdata``
for _p in (_HERE, _ROOT):
    if _p not in sys.path:
        sys.path.insert(0, _p)
if getattr(sys.modules.get("generator"), "__file__", "") is None:
    del sys.modules["generator"]

from dmp_testdata import GROUPS  # noqa: E402

from cdmp.apps.bench_dmp import demo_2d, demo_thesis  # noqa: E402
from generator import fit  # noqa: E402


@pytest.fixture(scope="session")
def thesis_demo():
    """14 DOF (7 joints, position, quaternion), 6.75 s at 1 kHz."""
    return demo_thesis()


@pytest.fixture(scope="session")
def thesis_primitive(thesis_demo):
    t, y = thesis_demo
    return fit(t, y, groups=GROUPS)


@pytest.fixture(scope="session")
def small_demo():
    """2-D, 1 s, 1000 samples."""
    return demo_2d()


@pytest.fixture(scope="session")
def small_primitive(small_demo):
    t, y = small_demo
    return fit(t, y)

