"""The shared get_state/set_state mechanism: in-place restores, clear errors, optional names."""

from __future__ import annotations

import types

import pytest
import torch

from faultloco.envs.saved_state import load_tensor_state, tensor_state


def _owner():
    return types.SimpleNamespace(a=torch.arange(3.0), b=torch.zeros(2, 2))


def test_restore_copies_in_place_and_saves_copies():
    owner = _owner()
    saved = tensor_state(owner, ("a", "b"))
    buffer = owner.a
    owner.a += 10.0
    assert saved["a"].tolist() == [0.0, 1.0, 2.0], "the saved state must not alias the live buffer"
    load_tensor_state(owner, ("a", "b"), saved)
    assert owner.a is buffer and owner.a.tolist() == [0.0, 1.0, 2.0]


def test_missing_or_misshapen_names_are_errors_unless_optional():
    owner = _owner()
    with pytest.raises(ValueError, match="no 'b'"):
        load_tensor_state(owner, ("a", "b"), {"a": torch.ones(3)})
    with pytest.raises(ValueError, match=r"a has shape \(4,\)"):
        load_tensor_state(owner, ("a",), {"a": torch.ones(4)})
    load_tensor_state(owner, ("a", "b"), {"a": torch.ones(3)}, optional=("b",))
    assert owner.a.tolist() == [1.0, 1.0, 1.0] and owner.b.abs().sum() == 0
