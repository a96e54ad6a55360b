"""DepGraph structural pruning (Fang et al. 2023), the paper's "structural" baseline.

Torch-Pruning's `GroupNormPruner` groups and importance: group-sparsity training on every coupled
group (`channel_pruning.group_lasso_gradient`, GroupNormPruner's rule reg·α^(normalized rank)·w,
re-implemented because torch_pruning 1.6.1's `regularize` mis-indexes ConvTranspose2d inputs), then
pruning the groups with the smallest group L2 norm, then finetuning. Half the MJP stage 2–4 budget is sparsity training. Pruned: the dense
tail's channel groups, DeiT's MLP hidden units and whole attention heads (`num_heads`/`head_dim`
updated after the step); coverage in `channel_pruning`. Knob: the group ratio (also the head ratio).
"""

from __future__ import annotations

from mjpbench.methods.channel_pruning import ChannelPruner


class DepGraphPruner(ChannelPruner):
    name = "structural"
    summary = "DepGraph (Fang 2023): group-sparsity training, group pruning incl. attention heads, finetune"
    method = "structural"
    sparsity_fraction = 0.5
