"""The paper's reported numbers, typed in from `shared/paper/mjp-paper.tex`.

These are citations of the paper (nuScenes val, RTX 4090 timings, 24-epoch training for Tables
I and II, 12 epochs for Table III and the ablations), never results of this toolkit. Reports show
them only under `--with-paper`, in rows labelled `PAPER_SOURCE`, beside ours and never averaged
with them.

Units are the paper's: mAP, NDS, mIoU and the per-class IoUs in percent; mATE..mAAE as printed
(metres, 1 - IoU, radians, m/s, 1 - accuracy); GFLOPs as printed (the paper writes "GFlops"; the
field's counters count one multiply-accumulate as one FLOP); latency in milliseconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

PAPER_SOURCE = "paper (nuScenes val, reported)"


@dataclass(frozen=True)
class PaperRow:
    """One reported row: a label as the paper prints it, the pruning ratio when the paper states
    it (None when it does not), and the reported values by this toolkit's metric names."""

    label: str
    ratio: float | None
    values: dict[str, float] = field(default_factory=dict)
    where: str = ""  # the table or section of the paper the numbers come from


# Table I (table:sota_3d), rows "Ours (Anchor)" and "Ours (50\% Pruned)".
DETECTION: tuple[PaperRow, ...] = (
    PaperRow("Ours (Anchor)", 0.0, {"gflops": 652.4, "latency_ms_median": 141.2, "mAP": 68.4, "NDS": 72.2,
                                    "mATE": 0.242, "mASE": 0.229, "mAOE": 0.319, "mAVE": 0.228, "mAAE": 0.129},
             "Table I"),
    PaperRow("Ours (50% Pruned)", 0.5, {"gflops": 423.8, "latency_ms_median": 97.3, "mAP": 66.8, "NDS": 70.8,
                                        "mATE": 0.253, "mASE": 0.234, "mAOE": 0.353, "mAVE": 0.267, "mAAE": 0.126},
             "Table I"),
)

# Table II (table:sota_map), rows "Ours (Anchor)" and "Ours (30\% Pruned)"; class columns in the
# paper's order Drivable, Ped. Cross, Walkway, Stopline, Carpark, Divider.
SEGMENTATION: tuple[PaperRow, ...] = (
    PaperRow("Ours (Anchor)", 0.0, {"gflops": 683.8, "latency_ms_median": 147.7, "mIoU": 62.2,
                                    "iou.drivable_area": 84.9, "iou.ped_crossing": 61.6, "iou.walkway": 67.3,
                                    "iou.stop_line": 51.7, "iou.carpark_area": 56.4, "iou.divider": 55.1},
             "Table II"),
    PaperRow("Ours (30% Pruned)", 0.3, {"gflops": 516.3, "latency_ms_median": 111.7, "mIoU": 61.4,
                                        "iou.drivable_area": 83.3, "iou.ped_crossing": 59.2, "iou.walkway": 66.3,
                                        "iou.stop_line": 51.0, "iou.carpark_area": 55.6, "iou.divider": 53.9},
             "Table II"),
)

# Tables I and II by task.
BY_TASK: dict[str, tuple[PaperRow, ...]] = {"det": DETECTION, "seg": SEGMENTATION}


def reported_value(task: str, ratio: float, name: str) -> float | None:
    """What Table I (det) or II (seg) reports as `name` at `ratio`; None where it reports no such row or value."""
    for row in BY_TASK[task]:
        if row.ratio == ratio:
            return row.values.get(name)
    return None


# Table III (table:deletion_method). The paper does not state the ratio of this comparison (its
# MJP GFLOPs, 423.4, sit next to Table I's 50 % row), so `ratio` is None. GFLOPs and latency are
# "the average performance across the specified tasks" (§Effect of Different Pruning Methods).
METHODS: tuple[PaperRow, ...] = (
    PaperRow("Weight", None, {"mAP": 27.3, "mIoU": 22.4, "gflops": 549.2, "latency_ms_median": 125.5}, "Table III"),
    PaperRow("Filter", None, {"mAP": 13.9, "mIoU": 11.0, "gflops": 155.7, "latency_ms_median": 49.4}, "Table III"),
    PaperRow("Structural", None, {"mAP": 42.5, "mIoU": 34.1, "gflops": 412.0, "latency_ms_median": 97.2}, "Table III"),
    PaperRow("Learning", None, {"mAP": 43.8, "mIoU": 34.6, "gflops": 486.7, "latency_ms_median": 111.4}, "Table III"),
    PaperRow("Ours (MJP)", None, {"mAP": 45.1, "mIoU": 35.8, "gflops": 423.4, "latency_ms_median": 95.3}, "Table III"),
)

# Which of this toolkit's method names each Table III row corresponds to (DESIGN.md §5).
METHOD_NAMES: dict[str, str] = {
    "Weight": "weight",
    "Filter": "filter",
    "Structural": "structural",
    "Learning": "learned",
    "Ours (MJP)": "mjp",
}


@dataclass(frozen=True)
class ViewsAblation:
    """§Performance Variations with Different Numbers of Views, at ratio 0.5, 12 epochs: the
    paper quotes only the end points (1 view → up to 6 views); its figure is not in the source."""

    ratio: float = 0.5
    views: tuple[int, int] = (1, 6)
    mAP: tuple[float, float] = (46.6, 48.9)
    mIoU: tuple[float, float] = (32.2, 33.1)  # the paper: "with four and six images"
    gflops: tuple[float, float] = (423.8, 511.5)
    latency_ms: tuple[float, float] = (97.3, 123.9)
    statement: str = (
        "mAP rises by up to 5% (46.6 to 48.9) with up to six images; mIoU rises slightly (32.2 to 33.1) "
        "with four and six images; GFLOPs rise by 20% (423.8 to 511.5) and latency by 33% (97.3 to 123.9 ms)."
    )


VIEWS = ViewsAblation()

# §Performance Variations with Cropping Ratio (12 epochs): the paper's figure has no numbers in
# the source, only these statements.
RATIO_STATEMENTS: tuple[str, ...] = (
    "Detection: performance generally declines with pruning; the decline is marginal up to 50% and "
    "significant at 60%; a 10% ratio slightly improves performance.",
    "Segmentation is more sensitive: at 10% and 30% the decline stays within 2 points of the unpruned "
    "model; at 50% performance decreases by 7%.",
)
