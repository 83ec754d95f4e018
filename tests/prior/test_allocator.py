import ctypes
import sys

import pytest
import torch

import prior.render.allocator
from prior import keep_freed_memory


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc only")
def test_keep_freed_memory_takes_effect_on_glibc_and_is_idempotent():
    if not hasattr(ctypes.CDLL(None), "gnu_get_libc_version"):
        pytest.skip("not glibc")
    assert keep_freed_memory() is True
    assert keep_freed_memory() is True
    # Allocation still works afterwards, small and large.
    assert torch.ones(1 << 24).sum() == float(1 << 24)


def test_keep_freed_memory_is_a_no_op_without_mallopt(monkeypatch):
    def no_libc(*args, **kwargs):
        raise OSError("no libc here")

    monkeypatch.setattr(prior.render.allocator.ctypes, "CDLL", no_libc)
    assert keep_freed_memory() is False
    monkeypatch.setattr(prior.render.allocator.sys, "platform", "darwin")
    assert keep_freed_memory() is False
