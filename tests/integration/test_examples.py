"""Every script in examples/ runs as a user would run it (a fresh interpreter, from the repository root)
and prints what its docstring promises."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))
EXPECT = {
    "run_scenario.py": ["paper-encircle-5v1: 5 agents, encircled at", "metrics.json", "timeseries.parquet"],
    "custom_avoidance.py": ["hooke (paper)", "linear repulsion"],
    "custom_detector.py": ["box (", "north"],
}


def test_every_example_is_checked():
    assert {p.name for p in EXAMPLES} == set(EXPECT)


@pytest.mark.slow
@pytest.mark.parametrize("script", EXAMPLES, ids=lambda p: p.name)
def test_example_runs(script, tmp_path):
    args = [sys.executable, str(script)] + ([str(tmp_path / "out")] if script.name == "run_scenario.py" else [])
    r = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    for text in EXPECT[script.name]:
        assert text in r.stdout, r.stdout
