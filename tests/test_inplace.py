"""masked_assign: a masked update of a persistent buffer, in place, in one op."""

from __future__ import annotations

import torch

from faultloco.envs.inplace import masked_assign


def test_masked_rows_take_the_new_values_in_the_same_storage():
    buf = torch.zeros(4, 3)
    ptr = buf.data_ptr()
    mask = torch.tensor([True, False, True, False])
    out = masked_assign(buf, mask[:, None], torch.arange(12.0).reshape(4, 3))
    assert out is buf and buf.data_ptr() == ptr
    torch.testing.assert_close(buf, torch.tensor([[0.0, 1, 2], [0, 0, 0], [6, 7, 8], [0, 0, 0]]))


def test_new_values_broadcast_and_cast_to_the_buffer():
    delay = torch.full((3,), 7, dtype=torch.int32)
    masked_assign(delay, torch.tensor([False, True, True]), torch.tensor([1, 2, 3]).to(torch.int32))
    assert delay.tolist() == [7, 2, 3] and delay.dtype == torch.int32
    feet = torch.zeros(2, 4)
    masked_assign(feet, torch.tensor([[True], [False]]), torch.tensor([0.5, 0.6]).unsqueeze(-1).expand(2, 4))
    assert feet.tolist() == [[0.5] * 4, [0.0] * 4]
