"""Fixtures shared by the tabular tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_torch_thread() -> Iterator[None]:
    """Run on one intra-op thread: the tabular tensors are tiny, and on a busy 2-core machine a
    second thread makes every small op ~10x slower through contention."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
