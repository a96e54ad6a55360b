"""Benchmark: does training reproduce a run? Rows of a scratch store (runs trained again with the
same run key) against the same run ids in the committed store, metric by metric.

For each run id in both stores: mAP and NDS (det) or mIoU (seg) in each, the largest absolute
difference over every `metric.*` field, the scene-level evidence's digest (`eval_scenes`) and
whether all metric fields are equal. A run trained on the same machine with the same threads is
expected to match exactly (the resume test checks every tensor of a killed-and-resumed run); a
difference measures how far the benchmark's numbers move when a run is repeated.

    .venv/bin/python benchmarks/rebuild_check.py --scratch runs/rebuild-store [--store results/store-small]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mjpbench import store as result_store
from mjpbench.report.aggregate import is_number


def _rows(store: Path) -> dict[str, dict]:
    return {str(r["run_id"]): r for r in result_store.iter_rows(store) if r.get("status") == "ok"}


def _headline(row: dict) -> str:
    keys = ("metric.mAP", "metric.NDS") if row.get("task") == "det" else ("metric.mIoU",)
    return " ".join(f"{k.split('.')[1]} {100 * float(row[k]):.2f}" for k in keys if is_number(row.get(k)))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scratch", type=Path, required=True, help="store of the runs trained again")
    parser.add_argument("--store", type=Path, default=Path("results/store-small"), help="the committed store")
    args = parser.parse_args()
    for path in (args.scratch, args.store):
        if not (path / result_store.ROWS_DIR).is_dir():
            print(f"error: {path}: not a results store (no {result_store.ROWS_DIR}/ folder)", file=sys.stderr)
            return 2
    again, committed = _rows(args.scratch), _rows(args.store)
    both = sorted(set(again) & set(committed))
    if not both:
        print(f"error: {args.scratch}: no finished run that {args.store} also holds", file=sys.stderr)
        return 2
    for run_id in both:
        a, c = again[run_id], committed[run_id]
        fields = sorted(k for k in set(a) | set(c) if k.startswith("metric.") and (is_number(a.get(k)) or is_number(c.get(k))))
        diffs = [abs(float(a[k]) - float(c[k])) for k in fields if is_number(a.get(k)) and is_number(c.get(k))]
        unpaired = [k for k in fields if not (is_number(a.get(k)) and is_number(c.get(k)))]
        same = not unpaired and all(d == 0.0 for d in diffs)
        print(f"{run_id}\n  committed: {_headline(c)}\n  again:     {_headline(a)}\n"
              f"  {len(fields)} metric fields, largest |difference| {max(diffs, default=0.0):.3g}"
              f"{f', {len(unpaired)} in one row only' if unpaired else ''}; "
              f"eval scenes {'the same' if a.get('eval_scenes') == c.get('eval_scenes') else 'DIFFER'}; "
              f"{'identical' if same else 'not identical'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
