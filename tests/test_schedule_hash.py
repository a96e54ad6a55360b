import math

from dataclasses import replace

import pytest

import mjpbench.synth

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


def test_anchor_key_follows_everything_stage_1_depends_on():
    from mjpbench.presets import SMALL_V1
    from mjpbench.train.checkpoints import anchor_key

    def with_train(preset, **changes):
        return replace(preset, train=replace(preset.train, **changes))

    key = anchor_key(SMALL, "det", 0)
    assert key == anchor_key(with_train(SMALL, stage_iters=(SMALL.train.stage_iters[0], 1, 1, 1), val_samples=7), "det", 0)
    for changed in (with_train(SMALL, augment=False), with_train(SMALL, class_balanced=False),
                    with_train(SMALL, stage_iters=(5, 750, 750, 750)), with_train(SMALL, train_samples=10)):
        assert anchor_key(changed, "det", 0) != key
    assert anchor_key(SMALL, "seg", 0) != key and anchor_key(SMALL, "det", 1) != key
    # a preset without the aids does not name them in its key
    t = SMALL_V1.train
    before = {"batch_size": t.batch_size, "iters": t.stage_iters[0], "lr": (t.lr_start, t.lr_peak, t.warmup_fraction),
              "weight_decay": t.weight_decay, "train_samples": t.train_samples}
    assert anchor_key(SMALL_V1, "det", 0) == config_hash(
        {"task": "det", "seed": 0, "sensors": SMALL_V1.sensors, "model": SMALL_V1.model, "stage1": before,
         "world": mjpbench.synth.WORLD_VERSION})


def test_a_new_synthetic_world_changes_every_key_that_results_depend_on(monkeypatch):
    """Anchors, run checkpoints and store rows made on an older world are never reused on a newer one."""
    from mjpbench.sweep.spec import SweepSpec
    from mjpbench.train.checkpoints import anchor_key
    from mjpbench.train.trainer import TrainSpec

    spec = SweepSpec(name="s", preset="small")
    before = anchor_key(SMALL, "det", 0), TrainSpec(SMALL).key, spec.variant
    monkeypatch.setattr(mjpbench.synth, "WORLD_VERSION", mjpbench.synth.WORLD_VERSION + 1)
    after = anchor_key(SMALL, "det", 0), TrainSpec(SMALL).key, spec.variant
    assert all(b != a for b, a in zip(before, after))


def test_finetuning_stages_scale_the_schedule_and_the_anchor_keeps_its_key():
    from mjpbench.errors import InputError
    from mjpbench.presets import TrainConfig
    from mjpbench.train.checkpoints import anchor_key
    from mjpbench.train.schedule import stage_lr
    from mjpbench.train.trainer import TrainSpec

    cfg = replace(SMALL.train, finetune_lr_scale=0.1)
    assert stage_lr(cfg, 0, 100, finetuning=False) == pytest.approx(1e-4)  # the anchor: untouched
    assert stage_lr(cfg, 40, 100, finetuning=False) == pytest.approx(1e-3)
    assert stage_lr(cfg, 0, 100, finetuning=True) == pytest.approx(1e-5)
    assert stage_lr(cfg, 40, 100, finetuning=True) == pytest.approx(1e-4)
    assert stage_lr(cfg, 70, 100, finetuning=True) == pytest.approx(0.5e-4)
    assert stage_lr(SMALL.train, 40, 100, finetuning=True) == pytest.approx(1e-3)  # default: the paper's
    scaled = replace(SMALL, train=cfg)
    # Hashed only when set: every key of the default is the one it had before the option.
    assert config_hash(SMALL.train) == config_hash({k: v for k, v in vars(SMALL.train).items() if k != "finetune_lr_scale"})
    assert anchor_key(scaled, "det", 0) == anchor_key(SMALL, "det", 0)  # stage 1 does not see it
    assert TrainSpec(scaled).key != TrainSpec(SMALL).key
    for bad in (0, -1.0, 11, True, "0.1"):
        with pytest.raises(InputError, match="finetune_lr_scale"):
            TrainConfig(finetune_lr_scale=bad)
