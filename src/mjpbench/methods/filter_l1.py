"""Filter pruning by L1 norm (Li et al. 2017), the paper's "filter" baseline.

One-shot: in every prunable layer the filters with the smallest L1 norm go, the same fraction per
layer (`MagnitudeImportance(p=1, normalizer=None, group_reduction='first')`: the norm of the layer
that owns the group, as Li et al.), then the whole MJP stage 2–4 budget finetunes. Pruned: the
dense tail's convs and DeiT's MLP hidden units (coverage: `channel_pruning`). Knob: the per-layer
filter ratio.
"""

from __future__ import annotations

from mjpbench.methods.channel_pruning import ChannelPruner


class FilterL1Pruner(ChannelPruner):
    name = "filter"
    summary = "filter pruning (Li 2017): per-layer L1 norm of filters, prune the smallest, finetune"
    method = "filter"
    sparsity_fraction = 0.0
