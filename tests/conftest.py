import os

import pytest

# Tests run two per machine (pytest -n 2); one torch thread each avoids oversubscription.
os.environ.setdefault("OMP_NUM_THREADS", "1")

# Offline datasets (Minari's local root) that a test writes, record_replay=true included, go to a
# temporary folder, never the user's ~/.minari; tests/offline points it at their own per module.
if "MINARI_DATASETS_PATH" not in os.environ:
    import tempfile

    os.environ["MINARI_DATASETS_PATH"] = tempfile.mkdtemp(prefix="rlplaybook-test-minari-")


@pytest.fixture(autouse=True)
def _one_torch_thread():
    try:
        import torch
    except ImportError:  # tabular-only environments
        yield
        return
    torch.set_num_threads(1)
    yield
