"""The mask-reading benchmarks (benchmarks/mask_source.py) refuse a file that is not a run's masks
with one line naming it and exit 2, before evaluating anything."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def run(script: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


@pytest.mark.parametrize("script,prefix", [("object_coverage.py", ()), ("pruned_modality.py", ("--masks",))])
def test_a_missing_or_foreign_file_is_one_line_and_exit_2(tmp_path, script, prefix):
    missing = tmp_path / "final_model.pt"
    out = run(script, *prefix, str(missing))
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [f"error: {missing}: not a readable final model (FileNotFoundError)"]
    foreign = tmp_path / "stage2.pt"
    torch.save({"model": {}}, foreign)  # a checkpoint without a run spec: a stage-1 anchor's layout
    out = run(script, *prefix, str(foreign))
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1
    assert str(foreign) in out.stderr and "Traceback" not in out.stderr
