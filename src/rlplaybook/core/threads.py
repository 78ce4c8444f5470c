"""One thread count for both array libraries a run computes with: torch's intra-op threads
and the BLAS under numpy (the numpy acting passes, DQN's numpy TD step).

numpy's OpenBLAS starts its own threads once a matrix product is large enough (a 64-sample
batch through a 256-wide layer already is); on a small or shared machine they spin against
torch's threads, the envs and other processes. Measured on the 2-core development machine
with another process on the second core: DQN's numpy step at 256x256 took 4.97 ms with
OpenBLAS's default threads and 0.90 ms with one (docs/off_policy.md, "Speed").
"""

from __future__ import annotations

import torch
from threadpoolctl import threadpool_limits


def set_threads(n: int) -> None:
    """torch's intra-op threads and numpy's BLAS threads, both `n`, for the whole process."""
    torch.set_num_threads(n)
    threadpool_limits(limits=n, user_api="blas")
