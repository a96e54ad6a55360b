"""Network slimming (Liu et al. 2017), the paper's "weight" baseline.

Sparsity training with an L1 penalty on every BatchNorm scale γ of the pruned parts (Torch-Pruning's
`BNScalePruner.regularize`: sign(γ)·1e-4 added to the gradient), then one *global* threshold on
|γ| over all those channels (`MagnitudeImportance(p=1, normalizer=None, target_types=[BatchNorm])`,
`global_pruning=True`; the default `BNScaleImportance` normalizes per group, which makes the
"global" threshold uniform), then finetuning. Half of MJP's stage 2–4 budget is sparsity training,
half finetuning. Only layers with BatchNorm are ranked: the dense tail (fuser, BEV encoder, head);
DeiT has LayerNorm only and stays (coverage: `channel_pruning`). Knob: the global channel ratio.

On a freshly initialised model every γ is 1, and Torch-Pruning's global threshold then removes
nothing (all channels tie); rank on a trained anchor. In a matched comparison the knob is searched
on the anchor's γ but the threshold is re-taken after sparsity training, so the finetuned model's
GFLOPs can differ from the search's (reported as `match.achieved_relative_error`).
"""

from __future__ import annotations

from mjpbench.methods.channel_pruning import ChannelPruner


class SlimmingPruner(ChannelPruner):
    name = "weight"
    summary = "network slimming (Liu 2017): L1 on BN scales, one global channel threshold, finetune"
    method = "weight"
    sparsity_fraction = 0.5
