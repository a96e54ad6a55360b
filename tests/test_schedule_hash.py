import math
from dataclasses import replace

import pytest

from mjpbench.config_hash import canonical, config_hash
from mjpbench.presets import SMALL, PAPER
from mjpbench.train.schedule import lr_at


def test_lr_warms_linearly_over_first_40_percent_then_decays_to_zero():
    total = 100
    lrs = [lr_at(s, total, 1e-4, 1e-3, 0.4) for s in range(total + 1)]
    assert lrs[0] == pytest.approx(1e-4)
    assert lrs[20] == pytest.approx(1e-4 + 0.9e-3 * 0.5)
    assert lrs[40] == pytest.approx(1e-3)
    assert lrs[70] == pytest.approx(0.5e-3)
    assert lrs[100] == 0.0
    assert all(a <= b for a, b in zip(lrs[:40], lrs[1:41]))
    assert all(a >= b for a, b in zip(lrs[40:], lrs[41:]))


def test_config_hash_is_stable_and_sensitive():
    assert config_hash(SMALL) == config_hash(replace(SMALL))
    assert config_hash(SMALL) != config_hash(PAPER)
    assert config_hash(replace(SMALL.train, batch_size=3)) != config_hash(SMALL.train)
    assert config_hash({"a": 1.0, "b": (1, 2)}) == config_hash({"b": [1, 2], "a": 1})
    assert canonical((1.5, 2.0)) == [1.5, 2]
    assert len(config_hash(SMALL)) == 12
