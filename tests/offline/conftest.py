"""The module-scoped Pendulum datasets every offline test module shares (offline_datasets.py)."""

from __future__ import annotations

import pytest
from offline_datasets import build_datasets


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    """The three datasets in a fresh root, MINARI_DATASETS_PATH pointing at it for the module."""
    root = tmp_path_factory.mktemp("minari")
    mp = pytest.MonkeyPatch()
    mp.setenv("MINARI_DATASETS_PATH", str(root))
    build_datasets()
    yield root
    mp.undo()
