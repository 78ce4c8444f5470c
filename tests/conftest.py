import os

import pytest

# Tests run two per machine (pytest -n 2); one torch thread each avoids oversubscription.
os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture(autouse=True)
def _one_torch_thread():
    try:
        import torch
    except ImportError:  # tabular-only environments
        yield
        return
    torch.set_num_threads(1)
    yield
