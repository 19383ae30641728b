"""env/step_random.py: draws taken ahead of the compiled step are the draws the eager step makes, and the
compiled post-physics step no longer breaks its graph at each of them."""

from __future__ import annotations

import pytest
import torch

from env_cfgs import SMALL_ROUGH
from faultloco.envs import make_env
from faultloco.envs.step_random import StepRandom


def _phase(random: StepRandom) -> list[torch.Tensor]:
    """A phase with every kind of draw, shapes given both ways."""
    return [random.rand(5, 3), random.randn((4,)), random.randint(2, 9, (6,)), random.rand(torch.Size([2, 2]))]


def test_draws_taken_ahead_equal_the_direct_draws_bit_for_bit():
    direct = StepRandom(torch.Generator().manual_seed(3), "cpu")
    taped = StepRandom(torch.Generator().manual_seed(3), "cpu")
    want = [_phase(direct), _phase(direct)]
    with taped.recording("post"):
        recorded = _phase(taped)
    assert [c[0] for c in taped.tapes["post"]] == ["rand", "randn", "randint", "rand"]
    with taped.ahead("post"):
        ahead = _phase(taped)
    for step, got in zip(want, (recorded, ahead)):
        for a, b in zip(step, got, strict=True):
            assert a.dtype == b.dtype and torch.equal(a, b)
    assert torch.equal(direct.generator.get_state(), taped.generator.get_state())


def test_a_step_that_draws_otherwise_than_it_recorded_is_an_error():
    random = StepRandom(torch.Generator().manual_seed(0), "cpu")
    with random.recording("post"):
        random.rand(4)
    with pytest.raises(RuntimeError, match=r"draw 0 of this step is \('rand', \(5,\)\), but the recorded step drew "
                                           r"\('rand', \(4,\)\)"):
        with random.ahead("post"):
            random.rand(5)
    with pytest.raises(RuntimeError, match="took 0 of the 1 draws recorded for 'post'"):
        with random.ahead("post"):
            pass
    with pytest.raises(RuntimeError, match="no more draws"):
        with random.ahead("post"):
            random.rand(4), random.rand(4)
    assert random.rand(4).shape == (4,)  # outside the contexts: straight to the generator


def test_the_compiled_post_physics_step_breaks_its_graph_only_at_warp_launches():
    """Before the draws were taken ahead, each of its 15 draws split the step (47 breaks on CPU); now only the
    functions that launch Warp kernels (the kinematics refresh, the terrain lookup) do."""
    import torch._dynamo as dynamo

    env = make_env("go2_rough", 4, "cpu", **SMALL_ROUGH, **{"env.compile_step": False})
    env.step(torch.zeros(4, 12))
    env.sim.step()
    with env.random.recording("post"):
        env._post_physics()
    assert len(env.random.tapes["post"]) >= 10
    env.sim.step()
    with env.random.ahead("post"):
        explained = dynamo.explain(env._post_physics)()
    reasons = [r.reason for r in explained.break_reasons]
    assert reasons and all("torch.compiler.disable" in r for r in reasons), reasons
    assert explained.graph_break_count <= 12
