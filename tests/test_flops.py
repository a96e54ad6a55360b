"""MAC counting: hand-built layers, sparse conv from its kernel map, the whole model (fvcore ==
torch within 2 %, nothing uncounted, GFLOPs falling as the ratio rises)."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from _model_fixtures import TINY, synthetic_sample
from mjpbench.measure.flops import count_fvcore, count_macs, count_parameters, count_torch
from mjpbench.measure.run import measure_model
from mjpbench.model.lidar.sparse_conv import SparseFeatures, SubMConv3d, build_submanifold_map


class _Pair(nn.Module):
    """A Linear and a Conv2d side by side, registered under model names so the per-module
    breakdown can be checked."""

    def __init__(self) -> None:
        super().__init__()
        self.head = nn.Linear(7, 5)
        self.fuser = nn.Conv2d(3, 4, 3, padding=1)


def _pair_fn(model, x, img):
    return model.head(x), model.fuser(img)


@pytest.mark.parametrize("count", [count_fvcore, count_torch])
def test_linear_and_conv_macs_equal_hand_counts(count):
    torch.manual_seed(0)
    model = _Pair()
    x, img = torch.randn(3, 7), torch.randn(2, 3, 5, 6)
    report = count(model, _pair_fn, (x, img))
    linear = 3 * 7 * 5  # rows x in x out
    conv = 2 * 5 * 6 * 4 * 3 * 3 * 3  # batch x output pixels x C_out x C_in x k x k
    assert report.by_module["head"] == linear
    assert report.by_module["fuser"] == conv
    assert report.total == linear + conv
    assert report.by_module["other"] == 0


def _sparse_fn(model, feats, coords):
    x = SparseFeatures(feats, coords, (3, 3, 4), 1)
    return (model.sparse_encoder(x).features,)


class _Sparse(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.sparse_encoder = SubMConv3d(2, 3, 3)


@pytest.mark.parametrize("count", [count_fvcore, count_torch])
def test_sparse_conv_macs_are_kernel_map_pairs_times_channels(count):
    # Three active sites: (1,1,0), (1,1,1) are face neighbours, (1,1,3) is isolated.
    coords = torch.tensor([[0, 1, 1, 0], [0, 1, 1, 1], [0, 1, 1, 3]])
    kmap = build_submanifold_map(coords, (3, 3, 4), 3)
    # pairs: 3 identity + 2 (the neighbours see each other through opposite offsets)
    assert kmap.num_pairs == 5
    report = count(_Sparse(), _sparse_fn, (torch.randn(3, 2), coords))
    assert report.by_module["sparse_encoder"] == 5 * 2 * 3
    assert report.total == 30


@pytest.fixture(scope="module")
def sample_inputs():
    from mjpbench.measure.run import _forward_fn, _tensors_of  # the tensor-only adapter the CLI uses
    from mjpbench.model.batch import collate

    batch = collate([synthetic_sample(0)], TINY, with_targets=False)
    return _forward_fn, _tensors_of(batch)


@pytest.fixture(scope="module")
def tiny_model():
    from mjpbench.model.mjp_model import MJPModel

    torch.manual_seed(0)
    return MJPModel(TINY, "det").eval()


@pytest.fixture(scope="module")
def fvcore_by_ratio(tiny_model, sample_inputs):
    make_fn, inputs = sample_inputs
    # all on the inference path (predictor included), so only the ratio changes between them
    return {r: count_macs(tiny_model, make_fn(r, "hard", "topk"), inputs, "fvcore") for r in (0.0, 0.3, 0.6)}


def test_whole_model_has_no_uncounted_ops_and_every_module_counts(fvcore_by_ratio):
    r = fvcore_by_ratio[0.3]
    assert r.unsupported_ops == {}
    for name in ("predictor", "camera_backbone", "view_transform", "sparse_encoder", "fuser", "bev_encoder", "head"):
        assert r.by_module[name] > 0, name
    assert fvcore_by_ratio[0.0].by_module["predictor"] == r.by_module["predictor"]  # input-independent
    assert r.total == pytest.approx(sum(r.by_module.values()))


def test_gflops_fall_monotonically_as_the_ratio_rises(fvcore_by_ratio):
    totals = [fvcore_by_ratio[r].total for r in (0.0, 0.3, 0.6)]
    assert totals[0] > totals[1] > totals[2]
    for name in ("camera_backbone", "sparse_encoder"):
        parts = [fvcore_by_ratio[r].by_module[name] for r in (0.0, 0.3, 0.6)]
        assert parts[0] > parts[1] > parts[2], name


def test_sparse_encoder_count_matches_its_kernel_map_bookkeeping(tiny_model, sample_inputs, fvcore_by_ratio):
    # the sparse convs record pairs x C_in x C_out of their last forward; fvcore adds only the
    # BatchNorms (2 per element) on top of the gathered matmuls
    make_fn, inputs = sample_inputs
    with torch.no_grad():
        make_fn(0.6, "hard", "topk")(tiny_model, *inputs)
    sparse_macs = tiny_model.sparse_encoder.last_macs
    counted = fvcore_by_ratio[0.6].by_module["sparse_encoder"]
    assert sparse_macs <= counted < 1.1 * sparse_macs


def test_fvcore_and_torch_counters_agree_within_two_percent(tiny_model, sample_inputs, fvcore_by_ratio):
    make_fn, inputs = sample_inputs
    torch_report = count_macs(tiny_model, make_fn(0.3, "hard", "topk"), inputs, "torch")
    fv = fvcore_by_ratio[0.3]
    assert torch_report.total == pytest.approx(fv.total, rel=0.02)
    for name in ("camera_backbone", "sparse_encoder", "bev_encoder", "head"):
        assert torch_report.by_module[name] == pytest.approx(fv.by_module[name], rel=0.02), name


def test_parameters_per_module_sum_to_total(tiny_model):
    params = count_parameters(tiny_model)
    assert params["total"] == sum(v for k, v in params.items() if k != "total")
    assert params["index_multiplier"] == 0 and params["camera_backbone"] > 0


def test_measure_model_reports_realized_drop_and_latency(tiny_model):
    sample = synthetic_sample(0)
    result = measure_model(TINY, "det", 0.5, repeats=2, warmup=1, model=tiny_model, loaded=[sample])
    assert result.mode == "hard" and result.num_samples == 1
    assert abs(result.drop["voxels"] - 0.5) < 0.01 and abs(result.drop["tokens"] - 0.5) < 0.01
    assert result.latency is not None and result.latency.repeats == 2 and result.latency.includes_predictor
    assert result.latency.median_ms > 0 and result.latency.p90_ms >= result.latency.median_ms
    assert set(result.latency.by_module_median_ms) >= {"sparse_encoder", "head", "other"}
    d = result.to_dict()
    assert d["gflops"] == pytest.approx(result.flops.total / 1e9) and "samples_ms" not in d["latency"]


def test_fvcore_and_torch_agree_on_the_small_preset_model():
    from mjpbench.measure.run import _forward_fn, _tensors_of
    from mjpbench.model.batch import collate
    from mjpbench.model.mjp_model import MJPModel
    from mjpbench.presets import SMALL

    torch.manual_seed(0)
    model = MJPModel(SMALL, "det").eval()
    inputs = _tensors_of(collate([synthetic_sample(1)], SMALL, with_targets=False))
    fn = _forward_fn(0.5, "hard", "topk")
    fv, tc = count_macs(model, fn, inputs, "fvcore"), count_macs(model, fn, inputs, "torch")
    assert fv.unsupported_ops == {}
    assert tc.total == pytest.approx(fv.total, rel=0.02)


def test_latency_hooks_split_time_per_module_and_interleave_runs():
    from mjpbench.measure.latency import measure_latency

    ticks = iter(range(10_000))
    order = []

    class _Two(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.fuser = nn.Identity()
            self.head = nn.Linear(1, 1)

    model = _Two()

    def run(tag):
        def f():
            order.append(tag)
            return model.head(model.fuser(torch.zeros(1, 1)))

        return f

    # the fake clock advances one unit per reading: start, fuser pre/post, head pre/post, end
    reports = measure_latency(model, [run("a"), run("b")], repeats=3, warmup=1, clock=lambda: float(next(ticks)))
    assert order == ["a", "b"] * 4  # one of each per round, warm-up round included
    for r in reports:
        assert r.median_ms == 5e3 and r.p90_ms == 5e3 and r.repeats == 3
        assert r.by_module_median_ms["fuser"] == 1e3 and r.by_module_median_ms["head"] == 1e3
        assert r.by_module_median_ms["other"] == 3e3 and r.by_module_median_ms["sparse_encoder"] == 0
