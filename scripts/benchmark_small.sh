#!/usr/bin/env bash
# The committed small-preset benchmark (results/README.md), as lanes that run side by side on a
# 2-core machine (one torch thread each): `scripts/benchmark_small.sh a`, `... b` and `... c`.
# Its rows were made with the preset now called small-v1 (results/README.md), hence --preset.
# Rows go to results/store; checkpoints, the shared anchors and the scene cache to runs/.
# Lane a trains MJP det r = 0.5 first: lane b's matched comparison needs that row.
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
mjp=.venv/bin/mjpbench
case "${1:-}" in
  a)
    $mjp sweep ratio --preset small-v1 --task det --from 0.5 --to 0.5
    $mjp sweep ratio --preset small-v1 --task det --from 0 --to 0.1 --step 0.1
    $mjp sweep ratio --preset small-v1 --task det --from 0.3 --to 0.3
    $mjp sweep ratio --preset small-v1 --task det --from 0.6 --to 0.6
    $mjp sweep ratio --preset small-v1 --task seg --from 0 --to 0
    $mjp sweep ratio --preset small-v1 --task seg --from 0.3 --to 0.5 --step 0.2
    $mjp compare-methods --preset small-v1 --task det --methods random_cells,oracle,geometric
    ;;
  b)
    $mjp sweep views --preset small-v1 --views 2,4,6 --task det
    $mjp compare-methods --preset small-v1 --task det --methods random,weight,filter,structural,learned,magnitude
    ;;
  c)
    # MJP with standardised logits in the soft relaxation (method mjp_std), beside MJP in Table III.
    $mjp sweep ratio --preset small-v1 --task det --method mjp_std --from 0.5 --to 0.5
    # The control: the anchor finetuned for the same budget, nothing pruned (Table III's last row).
    $mjp sweep ratio --preset small-v1 --task det --method anchor_ft --from 0.5 --to 0.5
    .venv/bin/python benchmarks/paper_gflops.py --out results/paper_gflops --real ../shared/nuscenes-sample
    ;;
  *)
    echo "usage: $0 a|b|c" >&2
    exit 2
    ;;
esac
