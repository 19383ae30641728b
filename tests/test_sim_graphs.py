"""The physics and refresh graphs of ``Sim`` on CUDA: the call that records a graph does its work once.

``Sim._capture`` runs the function once (compiling its kernels) before recording it. The first GPU run of the
closed-form contacts' capture test (thirty-second session, H100) found a captured env 6.4 mm from an eager one in
every world after its first step: that call had also launched the new graph, so the first physics step of every
process advanced two policy steps. CPU has no CUDA graphs, so this test stands in Warp's capture and launch with
fakes that count: a recorded launch does nothing, a replayed graph does its function's work once."""

from __future__ import annotations

import pytest
import warp as wp


class _Recorder:
    """Fake ``wp.ScopedCapture`` / ``wp.capture_launch``: work done inside a capture is recorded, not run."""

    def __init__(self, monkeypatch, sim):
        self.runs: list[str] = []
        self.recording = False
        self.graphs: dict[object, str] = {}
        recorder = self

        class ScopedCapture:
            def __init__(self, device=None, **_):
                self.graph = object()

            def __enter__(self):
                recorder.recording, recorder.recorded = True, None
                return self

            def __exit__(self, *exc):
                recorder.recording = False
                recorder.graphs[self.graph] = recorder.recorded
                return False

        def capture_launch(graph, stream=None):
            recorder.runs.append(recorder.graphs[graph])

        monkeypatch.setattr(wp, "ScopedCapture", ScopedCapture)
        monkeypatch.setattr(wp, "capture_launch", capture_launch)
        monkeypatch.setattr(sim, "use_graph", True)  # as on CUDA with the mempool
        for name in ("_launch_step", "_launch_bare", "_launch_refresh", "_launch_state_refresh"):
            monkeypatch.setattr(sim, name, self._work(name))
        monkeypatch.setattr(sim, "_graphs", {})

    def _work(self, name: str):
        def work():
            if self.recording:
                self.recorded = name
            else:
                self.runs.append(name)
        return work


@pytest.mark.parametrize(("call", "work"), [
    (lambda sim: sim.step(), "_launch_step"),
    (lambda sim: sim.bare_physics_step(), "_launch_bare"),
    (lambda sim: sim.refresh(), "_launch_refresh"),
    (lambda sim: sim.refresh(state_only=True), "_launch_state_refresh"),
], ids=["step", "bare_physics_step", "refresh", "state_only_refresh"])
def test_each_captured_call_does_its_work_once_the_first_included(flat_env, monkeypatch, call, work):
    sim = flat_env.sim
    recorder = _Recorder(monkeypatch, sim)
    call(sim)
    assert recorder.runs == [work], "the call that recorded the graph must not also replay it"
    call(sim)
    call(sim)
    assert recorder.runs == [work] * 3
    assert list(recorder.graphs.values()) == [work]  # recorded once, replayed after


def test_inside_the_envs_capture_the_physics_step_launches_into_it(flat_env, monkeypatch):
    """While the env records its own graph (``external_capture``), the step's kernels go into that graph."""
    sim = flat_env.sim
    recorder = _Recorder(monkeypatch, sim)
    monkeypatch.setattr(sim, "external_capture", True)
    sim.step()
    assert recorder.runs == ["_launch_step"] and not recorder.graphs
