"""Fixtures for the library tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from library.store import Library


@pytest.fixture
def lib(tmp_path: Path) -> Library:
    """An empty library under ``tmp_path / "lib"`` (not created until the first write)."""
    return Library(tmp_path / "lib")
