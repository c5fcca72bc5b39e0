"""Fixtures shared by the test files."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture
def one_torch_thread():
    """One torch intra-op thread for the test (the learning tests' bounds were measured so), then
    the previous count back."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def config():
    """The vision config, `mrt_deploy.vision.load_config()` (for the vision test files; one per module)."""
    from mrt_deploy.vision import load_config

    return load_config()
