"""Suite-wide settings.

One torch thread: the tests run many small ops, where a second intra-op thread buys nothing, and on
a busy 2-core machine spinning OpenMP workers made the suite several times slower (measured: a
small-preset training step took 45 s with 2 threads and 5.5 s with 1 under a load average of 5).
"""

import torch

torch.set_num_threads(1)
