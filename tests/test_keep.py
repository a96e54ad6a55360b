"""Keep-mask selection: exact top-k counts, ties, groups, threshold, ratio checks, estimators."""

from __future__ import annotations

import math

import pytest
import torch

from mjpbench.errors import InputError
from mjpbench.model.keep import (
    check_ratio,
    keep_count,
    realized_drop,
    realized_drop_by_group,
    select_keep,
    straight_through_keep,
)


def test_topk_hand_case_with_tie_broken_by_lower_index() -> None:
    scores = torch.tensor([[0.1, 0.9, 0.5, 0.5]])
    assert select_keep(scores, 0.5).tolist() == [[False, True, True, False]]
    assert select_keep(scores, 0.25).tolist() == [[False, True, True, True]]


def test_keep_count_rounds_half_up() -> None:
    assert keep_count(5, 0.5) == 3  # 2.5 -> 3, not banker's 2
    assert keep_count(7, 0.5) == 4
    assert keep_count(10, 0.0) == 10
    assert keep_count(torch.tensor([5, 7, 1]), 0.5).tolist() == [3, 4, 1]


def test_each_leading_row_is_a_group() -> None:
    torch.manual_seed(0)
    scores = torch.randn(3, 6, 40)  # tokens (B, N, T)
    keep = select_keep(scores, 0.3)
    per_sample = keep.flatten(1).sum(1)
    assert per_sample.tolist() == [keep_count(240, 0.3)] * 3
    # The kept set of a sample is its top scores: every kept score >= every dropped score.
    for b in range(3):
        assert scores[b][keep[b]].min() >= scores[b][~keep[b]].max()


def test_explicit_groups_select_per_batch_index() -> None:
    torch.manual_seed(1)
    batch = torch.tensor([0] * 7 + [1] * 13 + [3] * 4)  # voxel_coords[:, 0], id 2 absent
    scores = torch.randn(batch.numel())
    keep = select_keep(scores, 0.5, groups=batch)
    assert [int(keep[batch == b].sum()) for b in (0, 1, 3)] == [4, 7, 2]
    assert torch.allclose(realized_drop_by_group(keep, batch), torch.tensor([3 / 7, 6 / 13, 2 / 4], dtype=torch.float64))


@pytest.mark.parametrize("ratio", [0.0, 0.1, 0.3, 0.5, 0.6, 0.9, 0.99])
def test_realized_fraction_equals_ratio_up_to_rounding(ratio: float) -> None:
    torch.manual_seed(2)
    n = 3 * 997
    keep = select_keep(torch.randn(n), ratio)
    assert int(keep.sum()) == math.floor((1 - ratio) * n + 0.5)
    assert abs(realized_drop(keep) - ratio) <= 0.5 / n + 1e-12


def test_ratio_zero_keeps_everything_even_with_ties() -> None:
    assert bool(select_keep(torch.zeros(2, 50), 0.0).all())


def test_kept_sets_shrink_monotonically_with_ratio() -> None:
    torch.manual_seed(3)
    scores = torch.randn(2, 500).round(decimals=1)  # many ties on purpose
    previous = select_keep(scores, 0.0)
    for ratio in (0.1, 0.2, 0.35, 0.5, 0.7, 0.95):
        keep = select_keep(scores, ratio)
        assert not bool((keep & ~previous).any()), f"ratio {ratio} keeps a unit a lower ratio dropped"
        previous = keep


def test_threshold_mode_is_sigmoid_at_least_half() -> None:
    scores = torch.tensor([-2.0, -1e-7, 0.0, 3.0])
    assert select_keep(scores, 0.0, mode="threshold").tolist() == [False, False, True, True]
    # On logits the edge is exact; sigmoid(-1e-7) rounds to 0.5 in float32 and would keep it.
    assert (torch.sigmoid(scores[[0, 3]]) >= 0.5).tolist() == [False, True]


@pytest.mark.parametrize("bad", [1.0, -0.1, float("nan"), "half", None])
def test_bad_ratio_is_an_input_error_naming_ratio(bad: object) -> None:
    with pytest.raises(InputError, match=r"^ratio: "):
        check_ratio(bad)  # type: ignore[arg-type]
    with pytest.raises(InputError, match=r"^ratio: "):
        select_keep(torch.zeros(4), bad)  # type: ignore[arg-type]


def test_bad_mode_and_temperature() -> None:
    with pytest.raises(InputError, match=r"^mode: "):
        select_keep(torch.zeros(4), 0.5, mode="random")  # type: ignore[arg-type]
    with pytest.raises(InputError, match=r"^temperature: "):
        straight_through_keep(torch.zeros(4), 0.5, temperature=0.0)


def test_realized_drop_counts_false_entries() -> None:
    assert realized_drop(torch.tensor([True, False, False, True])) == 0.5
    assert realized_drop(torch.zeros(0, dtype=torch.bool)) == 0.0


def test_straight_through_forward_is_exact_topk_and_gradient_flows() -> None:
    torch.manual_seed(4)
    scores = torch.randn(2, 300, requires_grad=True)
    weights = straight_through_keep(scores, 0.4, temperature=0.5)
    hard = select_keep(scores.detach(), 0.4)
    assert torch.equal(weights.detach(), hard.float())  # exactly 0/1, no rounding residue
    (weights * torch.linspace(-1, 1, 300)).sum().backward()
    assert scores.grad is not None and bool((scores.grad != 0).all())


def test_threshold_straight_through_matches_threshold_selection() -> None:
    scores = torch.tensor([-1.0, 0.5, 2.0], requires_grad=True)
    weights = straight_through_keep(scores, 0.0, mode="threshold")
    assert weights.tolist() == [0.0, 1.0, 1.0]
    weights.sum().backward()
    assert torch.allclose(scores.grad, torch.sigmoid(scores.detach()) * (1 - torch.sigmoid(scores.detach())))


def test_gumbel_variant_keeps_exact_count_is_seeded_and_differentiable() -> None:
    scores = torch.randn(1, 200, generator=torch.Generator().manual_seed(5), requires_grad=True)
    first = straight_through_keep(scores, 0.5, gumbel=True, generator=torch.Generator().manual_seed(9))
    again = straight_through_keep(scores, 0.5, gumbel=True, generator=torch.Generator().manual_seed(9))
    other = straight_through_keep(scores, 0.5, gumbel=True, generator=torch.Generator().manual_seed(10))
    assert torch.equal(first, again)
    assert not torch.equal(first, other)  # the noise explores different boundary units
    assert set(first.detach().unique().tolist()) == {0.0, 1.0}
    assert int(first.sum()) == 100
    first.sum().backward()
    assert scores.grad is not None and float(scores.grad.abs().sum()) > 0


def test_straight_through_with_nothing_dropped_still_has_gradient() -> None:
    scores = torch.randn(10, requires_grad=True)
    weights = straight_through_keep(scores, 0.0)
    assert bool((weights == 1).all())
    weights.sum().backward()
    assert bool((scores.grad > 0).all())
