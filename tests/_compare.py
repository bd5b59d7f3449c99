"""Deep equality of saved states, for the tests that check a refused load left an object as it was."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase


def same_state(a, b) -> bool:
    """Deep equality of state dicts: tensors bit for bit (dtype and shape too), TensorDicts leaf by leaf,
    containers item by item (a list never equals a tuple), anything else by ``==``."""
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b)
    if isinstance(a, TensorDictBase):
        keys = set(a.keys(True, True))
        return (isinstance(b, TensorDictBase) and a.batch_size == b.batch_size and keys == set(b.keys(True, True))
                and all(same_state(a.get(k), b.get(k)) for k in keys))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same_state(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(same_state(x, y) for x, y in zip(a, b))
    return a == b


def assert_load_refused(obj, state, match: str, what: str = ""):
    """``obj.load_state_dict(state)`` raises a ValueError matching ``match`` and leaves ``obj``'s state as it was;
    returns that state (what ``obj`` held before the refused load)."""
    import pytest

    before = obj.state_dict()
    with pytest.raises(ValueError, match=match):
        obj.load_state_dict(state)
    assert same_state(obj.state_dict(), before), what
    return before
