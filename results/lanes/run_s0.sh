#!/usr/bin/env bash
# Lane of 2026-12-17, pinned at d53e040 (worktree /work/lane-wt): the det seed-0 anchor at the small
# preset's 6000 iterations, copied to results/anchors once finished (only git survives a session), then
# runs/lane/s0.toml into results/store-small. Resumable: partials every 300 s, finished rows skipped.
set -euo pipefail
cd /work/main
export OMP_NUM_THREADS=2 PYTHONPATH=/work/lane-wt/src
py=.venv/bin/python
$py -m mjpbench train --preset small --task det --ratio 0 --stop-after 1 --seed 0 --curve-points 8 \
  --out runs/lane/det-s0 --anchors runs/anchors --cache runs/cache
for d in runs/anchors/det-small-*; do
  [ -f "$d/stage1.pt" ] && mkdir -p "results/anchors/$(basename "$d")" && cp -n "$d/stage1.pt" "results/anchors/$(basename "$d")/"
done
$py -m mjpbench run runs/lane/s0.toml --store results/store-small --work runs
