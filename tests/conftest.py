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


#: the pgm functions that take ``backend=``
ENGINE_FUNCTIONS = ("forward_backward", "log_likelihood", "expected_counts", "viterbi",
                    "sample_paths")


class EngineOn:
    """``pgm`` with ``backend=name`` bound in the engine functions (everything else as is)."""

    def __init__(self, name: str):
        self.backend = name

    def __getattr__(self, attr):
        import functools

        import pgm

        value = getattr(pgm, attr)
        return functools.partial(value, backend=self.backend) if attr in ENGINE_FUNCTIONS \
            else value


def _engine_fixture(params):
    @pytest.fixture(scope="module", params=params)
    def fixture(request):
        """Run a module's tests once per backend: its global name ``pgm`` is replaced by an
        :class:`EngineOn` that passes ``backend=`` to the engine functions (the library has
        no global flag; calls through models and inference use ``backend="auto"``)."""
        with pytest.MonkeyPatch.context() as patch:
            if hasattr(request.module, "pgm"):
                patch.setattr(request.module, "pgm", EngineOn(request.param))
            yield request.param
    return fixture


#: every backend that runs everything (numba's compiled loops, torch's step loops)
backend = _engine_fixture(["numba", "torch"])
#: and the parallel scan (slow on the long chains of some modules: run with -m slow)
any_backend = _engine_fixture(["numba", "torch", pytest.param("scan", marks=pytest.mark.slow)])
