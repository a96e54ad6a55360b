"""SceneDataset over the synthetic world (a stand-in generator, and the real one when present) and
over nuScenes dataroots; the npz cache."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from torch.utils.data import DataLoader

import mjpbench.synth
from mjpbench.data.dataset import (
    VAL_INDEX_OFFSET,
    SceneDataset,
    cache_path,
    collate_samples,
    render_into_cache,
    sample_from_arrays,
    sample_to_arrays,
)
from mjpbench.data.nuscenes_writer import write_dataroot
from mjpbench.errors import InputError
from mjpbench.presets import PAPER, SMALL
from test_nuscenes_writer import assert_same_content, make_sample

SAMPLE_ROOT = Path(__file__).resolve().parents[2] / "shared" / "nuscenes-sample"
HAS_SYNTH = hasattr(mjpbench.synth, "generate_sample")  # the synthetic world is written in parallel


class FakeWorld:
    """Stands in for `generate_sample`: records calls, returns a hand-built sample per (seed, index)."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, int, int]] = []

    def __call__(self, preset, seed, index):
        self.calls.append((preset.name, seed, index))
        return make_sample(seed * 7919 + index % 7919, token=f"syn-{seed}-{index}", with_map=index % 2 == 0)


@pytest.fixture
def fake_world(monkeypatch) -> FakeWorld:
    world = FakeWorld()
    monkeypatch.setattr(mjpbench.synth, "generate_sample", world, raising=False)
    return world


def test_synthetic_splits_are_disjoint_and_recorded(fake_world):
    train = SceneDataset.synthetic("small", seed=3, split="train", count=3)
    val = SceneDataset.synthetic(SMALL, seed=3, split="val", count=2)
    assert (len(train), len(val)) == (3, 2)
    assert [s.token for s in train] == ["syn-3-0", "syn-3-1", "syn-3-2"]
    assert [val[i].token for i in range(2)] == [f"syn-3-{VAL_INDEX_OFFSET}", f"syn-3-{VAL_INDEX_OFFSET + 1}"]
    assert train[-1].token == "syn-3-2"
    assert (train.source, train.preset_name, train.split, train.seed, train.dataroot) == ("synthetic", "small", "train", 3, None)
    assert val.describe() == {"source": "synthetic", "preset": "small", "split": "val", "seed": 3, "count": 2, "dataroot": None}
    with pytest.raises(IndexError):
        train[3]


def test_bad_arguments_are_input_errors():
    with pytest.raises(InputError, match="split 'test': choose from train, val"):
        SceneDataset.synthetic("small", 0, "test", 1)
    with pytest.raises(InputError, match="unknown preset 'huge'"):
        SceneDataset.synthetic("huge", 0, "train", 1)
    with pytest.raises(InputError, match="count: must be within"):
        SceneDataset.synthetic("small", 0, "train", -1)


def test_cache_hits_skip_generation_and_keep_content(fake_world, tmp_path):
    ds = SceneDataset.synthetic("small", seed=1, split="train", count=2, cache_dir=tmp_path)
    first = [ds[0], ds[1]]
    assert fake_world.calls == [("small", 1, 0), ("small", 1, 1)]
    again = [ds[0], ds[1]]
    assert fake_world.calls == [("small", 1, 0), ("small", 1, 1)]  # served from the cache
    for a, b in zip(first, again):
        assert_same_content(a, b)
        for ca, cb in zip(a.cameras, b.cameras):
            np.testing.assert_array_equal(ca.image, cb.image)  # lossless, unlike the JPEG dataroot
    path = cache_path(tmp_path, SMALL, 1, 0)
    assert path.is_file() and path.parent.name.startswith("small-")
    # Another preset or seed is another key; a damaged entry is re-rendered, not an error.
    assert cache_path(tmp_path, PAPER, 1, 0).parent != path.parent
    assert cache_path(tmp_path, SMALL, 2, 0) != path
    path.write_bytes(b"garbage")
    assert ds[0].token == "syn-1-0"
    assert fake_world.calls[-1] == ("small", 1, 0)
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".")]  # no temp files left


def test_cache_key_follows_the_world_version(fake_world, tmp_path, monkeypatch):
    import mjpbench.synth

    ds = SceneDataset.synthetic("small", seed=1, split="train", count=1, cache_dir=tmp_path)
    ds[0]
    old_path = cache_path(tmp_path, SMALL, 1, 0)
    assert old_path.is_file()
    monkeypatch.setattr(mjpbench.synth, "WORLD_VERSION", mjpbench.synth.WORLD_VERSION + 1)
    new_path = cache_path(tmp_path, SMALL, 1, 0)
    assert new_path != old_path and new_path.name == old_path.name
    # The entry of the older world is not served: the sample is rendered again under the new key.
    ds[0]
    assert fake_world.calls == [("small", 1, 0), ("small", 1, 0)]
    assert new_path.is_file()


def test_sample_arrays_round_trip_exact():
    sample = make_sample(5, token="x", scene="s")
    sample.boxes.tokens = [f"b{i}" for i in range(len(sample.boxes))]
    back = sample_from_arrays(sample_to_arrays(sample))
    assert_same_content(sample, back)
    assert (back.token, back.scene, back.source, back.boxes.tokens) == ("x", "s", "synthetic", sample.boxes.tokens)
    empty = make_sample(6, n_boxes=1, with_map=False)
    empty.boxes = type(empty.boxes).empty()
    assert len(sample_from_arrays(sample_to_arrays(empty)).boxes) == 0


def test_dataloader_with_collate_samples(fake_world):
    ds = SceneDataset.synthetic("small", seed=0, split="train", count=3)
    batches = list(DataLoader(ds, batch_size=2, collate_fn=collate_samples))
    assert [[s.token for s in b] for b in batches] == [["syn-0-0", "syn-0-1"], ["syn-0-2"]]


def test_from_written_dataroot(fake_world, tmp_path):
    samples = [fake_world(SMALL, 9, i) for i in range(2)]
    write_dataroot(samples, tmp_path / "root")
    ds = SceneDataset.from_dataroot(tmp_path / "root", "small", split="val")
    assert (len(ds), ds.source, ds.split, ds.seed, ds.preset_name) == (2, "nuscenes", "val", None, "small")
    assert ds.describe()["dataroot"] == str(tmp_path / "root")
    assert ds[1].token == "syn-9-1" and ds[1].source == "synthetic"


@pytest.mark.skipif(not SAMPLE_ROOT.is_dir(), reason=f"real nuScenes sample not found at {SAMPLE_ROOT}")
def test_from_real_dataroot():
    ds = SceneDataset.from_dataroot(SAMPLE_ROOT, "paper")
    assert len(ds) == 1 and ds.split == "all"
    assert ds[0].token == "ca9a282c9e77460f8360f564131a8af5" and len(ds[0].boxes) == 69


@pytest.mark.skipif(not HAS_SYNTH, reason="mjpbench.synth.generate_sample not available yet")
def test_real_generator_is_deterministic_and_cacheable(tmp_path):
    ds = SceneDataset.synthetic("small", seed=0, split="val", count=1, cache_dir=tmp_path)
    a = ds[0]
    b = ds[0]  # from the cache
    c = SceneDataset.synthetic("small", seed=0, split="val", count=1)[0]  # rendered again
    assert_same_content(a, b)
    assert_same_content(a, c)


def test_parallel_rendering_writes_the_files_serial_rendering_writes(tmp_path):
    # Two spawned workers (the real world: a monkeypatched one does not reach them) fill one cache,
    # this process another; every cached file is byte-identical, and progress counts every sample.
    def splits(cache):
        return [SceneDataset.synthetic("tiny", seed=3, split=split, count=count, cache_dir=cache)
                for split, count in (("train", 3), ("val", 2))]

    counted: list[int] = []
    assert render_into_cache(splits(tmp_path / "par"), 2, counted.append) == 5
    assert sum(counted) == 5 and len(counted) == 2  # one chunk per split
    assert render_into_cache(splits(tmp_path / "ser"), 1) == 5
    par = sorted(p.relative_to(tmp_path / "par") for p in (tmp_path / "par").rglob("*.npz"))
    ser = sorted(p.relative_to(tmp_path / "ser") for p in (tmp_path / "ser").rglob("*.npz"))
    assert len(par) == 5 and par == ser
    for rel in par:
        assert (tmp_path / "par" / rel).read_bytes() == (tmp_path / "ser" / rel).read_bytes()
