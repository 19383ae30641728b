"""PackedLog: the captured step's log scalars, copied out of the graph in one copy."""

from __future__ import annotations

import torch

from faultloco.envs.packed_log import PackedLog


def _log() -> dict[str, torch.Tensor]:
    return {"a": torch.tensor(1.5), "count": torch.tensor(3), "b": torch.tensor(-2.0), "vec": torch.arange(3.0)}


def test_unpack_gives_every_entry_in_order_with_its_value_and_dtype():
    log = _log()
    out = PackedLog(log).unpack()
    assert list(out) == list(log)
    for k, v in log.items():
        assert out[k].dtype == v.dtype and torch.equal(out[k], v)


def test_the_float_scalars_share_one_buffer_and_unpack_copies_it():
    packed = PackedLog(_log())
    assert packed.buffer.shape == (2,)  # "a" and "b"; the int64 and the vector entry stay apart
    first = packed.unpack()
    packed.buffer.copy_(torch.tensor([10.0, 20.0]))  # what the next replay of the graph does
    assert first["a"].item() == 1.5 and first["b"].item() == -2.0  # the earlier step's log is its own copy
    second = packed.unpack()
    assert second["a"].item() == 10.0 and second["b"].item() == 20.0


def test_an_empty_log_unpacks_to_an_empty_dict():
    assert PackedLog({}).unpack() == {}
