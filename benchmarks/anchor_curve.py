"""Benchmark helper: the learning curve of a stage-1 anchor, from its run.json or from a partial
checkpoint (a stage cut by the end of a session carries its curve so far), with the final per-class
AP and orientation / velocity errors of the last point.

    .venv/bin/python benchmarks/anchor_curve.py results/lanes/anchor-det-small-s0.json
    .venv/bin/python benchmarks/anchor_curve.py runs/anchors/det-small-830f2c255f23/stage1.partial.pt
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

KEYS = ("mAP", "NDS", "mATE", "mASE", "mAOE", "mAVE", "mAAE")


def curve_of(path: Path) -> list[dict]:
    if path.suffix == ".json":
        return json.loads(path.read_text())["learning_curve"]
    import torch

    return torch.load(path, map_location="cpu", weights_only=False)["curve"]


def main() -> None:
    if len(sys.argv) != 2 or not Path(sys.argv[1]).is_file():
        print("usage: anchor_curve.py RUN_JSON_OR_PARTIAL_CHECKPOINT (an existing file)", file=sys.stderr)
        sys.exit(2)
    curve = curve_of(Path(sys.argv[1]))
    if not curve:
        print("no curve points yet")
        return
    print(f"{'step':>6} " + " ".join(f"{k:>6}" for k in KEYS))
    for point in curve:
        m = point["metrics"]
        print(f"{point['step']:>6} " + " ".join(f"{100 * m[k]:>6.1f}" if k in ("mAP", "NDS") else f"{m[k]:>6.3f}" for k in KEYS))
    last = curve[-1]
    print(f"\nper class at step {last['step']}: AP (%), AOE, AVE")
    for name, values in last["metrics"].get("per_class", {}).items():
        cells = [f"{100 * values['AP']:5.1f}"] + [
            "    -" if values.get(e) is None or values[e] != values[e] else f"{values[e]:5.2f}" for e in ("AOE", "AVE")]
        print(f"{name:>22} " + " ".join(cells))


if __name__ == "__main__":
    main()
