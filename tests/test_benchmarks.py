"""Smoke test of the benchmark harness (`benchmarks/run.py --smoke`): tiny sizes, so that the harness
cannot rot. It checks that the JSON results, the figures and the README are produced; it asserts
nothing about wall-clock times (benchmarks are not part of the suite's timing)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
RUN = ROOT / "benchmarks" / "run.py"


@pytest.mark.skipif(not RUN.exists(), reason="benchmarks/ not present")
@pytest.mark.integration
def test_benchmark_harness_smoke(tmp_path):
    env = dict(os.environ, PYTHONHASHSEED="0")
    proc = subprocess.run(
        [sys.executable, str(RUN), "--smoke", "--out", str(tmp_path)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,  # a hang guard, not a timing assertion
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    results = tmp_path / "results" / "cpu"
    if not results.exists():  # the harness ran on another device
        results = next((tmp_path / "results").iterdir())
    expected = ["work_precision", "batch_tail", "throughput", "baselines", "gradients"]
    for name in expected:
        data = json.loads((results / f"{name}.json").read_text())
        assert "error" not in data, (name, data.get("error"))
        assert data["machine"]["cpu"] and data["machine"]["versions"]["jax"]
    wp = json.loads((results / "work_precision.json").read_text())
    assert wp["curves"] and wp["curves"][0]["points"][0]["max_rel_err"] is not None
    tp = json.loads((results / "throughput.json").read_text())
    assert tp["bandwidth"]["limit_gb_s"] > 0
    readme = (tmp_path / "README.md").read_text()
    for heading in (
        "## Targets",
        "## Work-precision",
        "## Throughput",
        "## Gradient cost",
        "## Baselines",
    ):
        assert heading in readme
    for fig in ("work_precision.png", "throughput.png", "batch_tail.png"):
        assert (tmp_path / "figures" / fig).stat().st_size > 1000
