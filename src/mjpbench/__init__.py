"""mjpbench: benchmarking and ablation toolkit for learned multi-modal joint input pruning."""

__version__ = "0.1.0"
