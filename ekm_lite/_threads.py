"""Torch's CPU thread count, set for a block of code and restored after it.

Training (``TrainConfig.threads``) and every MPC solve (``ekm_lite.mpc._controller.limit_threads``,
which also limits BLAS) run under a thread count of their own; neither may leave it changed
for the caller.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block on ``n`` torch CPU threads (0: leave the count alone), then restore it.

    Example:
        >>> before = torch.get_num_threads()
        >>> with torch_threads(1):
        ...     torch.get_num_threads()
        1
        >>> torch.get_num_threads() == before
        True
    """
    if n < 0:
        raise ValueError(f"the thread count must be >= 0 (0: leave it alone), got {n}")
    previous = torch.get_num_threads()
    if n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
