"""benchmarks/probe_expert_rows.py: the one-hot row gather equals indexing in values and gradients."""

import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "probe_expert_rows.py"
spec = importlib.util.spec_from_file_location("probe_expert_rows", SCRIPT)
probe = importlib.util.module_from_spec(spec)
spec.loader.exec_module(probe)


def test_expert_rows_match_indexing_in_values_and_gradients() -> None:
    diff = probe.agreement(batch=500, k=4, width=12, device="cpu")
    assert diff["rows"] == 0.0  # one nonzero term per sum: exact
    assert diff["grad"] < 1e-5, diff  # float32 sums of ~125 terms in another order


def test_cpu_run_reports_agreement_only(tmp_path) -> None:
    report = probe.main(["--batch", "300", "--device", "cpu", "--out", str(tmp_path / "p.json")])
    assert set(report["max_diff"]) == {"rows", "grad"} and "index_eager" not in report
    assert (tmp_path / "p.json").exists()
