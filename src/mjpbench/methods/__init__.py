"""The registry of pruning methods: one `Pruner` interface for input and model pruning.

A method turns a trained anchor into a pruned model at a setting (its *knob*) and says which
forward the pruned model runs. MJP is registered here like every other method.
"""

from __future__ import annotations

from mjpbench.methods.registry import METHODS, Pruner, get_method

__all__ = ["METHODS", "Pruner", "get_method"]
