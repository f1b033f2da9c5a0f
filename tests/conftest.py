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


@pytest.fixture(scope="module", params=["compiled", "torch"])
def chain_loops(request):
    """Run a module's tests twice: with pgm.chain's compiled (numba) step loops, which CPU
    tensors use by default, and with its torch step loops, which every other device uses."""
    import pgm.chain

    previous = pgm.chain.COMPILED
    pgm.chain.COMPILED = request.param == "compiled"
    yield request.param
    pgm.chain.COMPILED = previous
