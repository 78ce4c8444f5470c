"""The module-scoped Pendulum datasets every offline test module shares (offline_datasets.py)."""

from __future__ import annotations

import pytest
from offline_datasets import build_datasets, dataset_root


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    """The three datasets in a fresh root, MINARI_DATASETS_PATH pointing at it for the module."""
    yield from dataset_root(tmp_path_factory, build_datasets)
