#!/usr/bin/env bash
# mjp_heatmap with predictor_grad "target" (e146161), det seed 0, r = 0.5, on the 3000-iteration
# anchor: all four stages (stage 1 shared), then its stage 3 and 4 checkpoints probed. Resumable.
cd /work/main
export OMP_NUM_THREADS=1 PYTHONPATH=/work/iso-wt/src
.venv/bin/python -m mjpbench train --preset small --task det --ratio 0.5 --seed 0 --method mjp_heatmap \
  --out runs/probe/mjp_heatmap_target --anchors runs/anchors --cache runs/cache || exit 1
.venv/bin/python /work/iso-wt/benchmarks/keep_rules_zero_shot.py --rules none \
  --runs runs/probe/mjp_heatmap_target/stage2.pt runs/probe/mjp_heatmap_target/stage3.pt runs/probe/mjp_heatmap_target/stage4.pt
