"""Native thread pools pinned by the project (sf_policy.threads): every pool at the asked count, answers unchanged."""

import os

import numpy as np
import pytest
import threadpoolctl
import torch

from sf_policy.gpi import GPISelector
from sf_policy.networks import ModuleBank, ModuleShape
from sf_policy.threads import THREAD_ENVIRONMENT, native_thread_settings, pin_native_threads


def _decisions(selector, rng, count=20):
    picks = []
    for _ in range(count):
        state = rng.normal(size=3)
        candidates = rng.uniform(-1, 1, size=(256, 3))
        weights = rng.normal(size=(3, 16))
        picks.append(selector.select(state, candidates, weights).index)
    return picks


def test_pinning_sets_every_pool_and_the_environment_and_keeps_the_answers():
    threads_before = torch.get_num_threads()
    environment_before = {name: os.environ.get(name) for name in THREAD_ENVIRONMENT}
    bank = ModuleBank(ModuleShape(3, 3, 16), ["a", "b", "c"], seed=0).eval()
    selector = GPISelector(bank, "float32")
    try:
        threadpoolctl.threadpool_limits(limits=2)
        torch.set_num_threads(2)
        unpinned = _decisions(selector, np.random.default_rng(5))
        settings = pin_native_threads(1)
        assert settings["torch_intraop"] == 1
        assert all(info["num_threads"] == 1 for info in threadpoolctl.threadpool_info())
        assert any(key.startswith("blas:") for key in settings), settings
        assert all(os.environ[name] == "1" for name in THREAD_ENVIRONMENT)
        assert _decisions(selector, np.random.default_rng(5)) == unpinned
        assert native_thread_settings() == settings
    finally:
        pin_native_threads(threads_before)
        for name, value in environment_before.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def test_pinning_refuses_a_count_that_is_not_a_positive_integer():
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="threads"):
            pin_native_threads(bad)
