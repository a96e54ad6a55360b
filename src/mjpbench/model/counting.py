"""Whether a MAC counter is watching the ops that run now.

Two model parts take shortcuts that change which ops run but not what they compute (the sparse
conv's CSR reductions, the predictor's cached cell projection). Under a counter they take the
plain path instead, so that fvcore (a `torch.jit` trace) and torch's `FlopCounterMode` (a
dispatch mode) count the same multiply-accumulates for every input, as the model's definition
says.
"""

from __future__ import annotations

import torch
from torch.utils._python_dispatch import _get_current_dispatch_mode


def is_counting() -> bool:
    """True while tracing with `torch.jit` or under a torch dispatch mode."""
    return torch.jit.is_tracing() or _get_current_dispatch_mode() is not None
