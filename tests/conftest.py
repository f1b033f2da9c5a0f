"""Shared fixtures for the test suite."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(scope="module")
def torch_single_thread():
    """Run a module's many tiny tensor operations on one intra-op thread.

    On a small, busy machine torch's thread pool costs far more than it saves for (S, S)
    tensors with S < 30 (ten times slower under load); the previous setting is restored.
    """
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
