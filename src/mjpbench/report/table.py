"""A report table as data: typed columns, rows of cells (text or `Stat`), and cell formatting.

Renderers (Markdown, LaTeX) differ only in how they spell ± and a missing value, so the numbers
are formatted here, once, by the column's kind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mjpbench.report.aggregate import Stat

# Column kinds and what they print.
#   text  - as is
#   ratio - a pruning ratio, 2 decimals
#   pct   - a percentage (already scaled), 1 decimal as the paper prints mAP / mIoU
#   err   - nuScenes true-positive errors, 3 decimals as the paper prints them
#   ms    - milliseconds, 1 decimal
#   sig   - GFLOPs: at least 4 significant digits and at least 1 decimal (652.4, 0.1745)
#   frac  - a fraction of a reference (GFLOPs over the control's), 3 decimals
#   delta - a difference in percentage points, signed, with its interval and "*" when the
#           interval excludes 0
KINDS: tuple[str, ...] = ("text", "ratio", "pct", "err", "ms", "sig", "frac", "delta")

Cell = str | Stat


@dataclass(frozen=True)
class Column:
    key: str
    header: str  # plain text / Markdown
    latex: str  # LaTeX (already escaped)
    kind: str = "text"

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"column {self.key}: unknown kind {self.kind!r}")


@dataclass(frozen=True)
class Table:
    """One table of the report. `blocks` are row indices before which a rule is drawn (e.g. where
    the paper's reported rows start)."""

    key: str
    title: str
    caption: str
    columns: tuple[Column, ...]
    rows: tuple[tuple[Cell, ...], ...]
    blocks: tuple[int, ...] = ()
    notes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for i, row in enumerate(self.rows):
            if len(row) != len(self.columns):
                raise ValueError(f"table {self.key}: row {i} has {len(row)} cells for {len(self.columns)} columns")

    def index(self, key: str) -> int:
        for i, col in enumerate(self.columns):
            if col.key == key:
                return i
        raise KeyError(key)

    def cell(self, row: int, key: str) -> Cell:
        """The cell of `row` in the column named `key`."""
        return self.rows[row][self.index(key)]

    def text(self, row: int, key: str) -> str:
        """That cell as the Markdown renderer prints it."""
        return format_cell(self.cell(row, key), self.columns[self.index(key)].kind)

    def formatted(self, pm: str = "±", missing: str = "–") -> list[list[str]]:
        return [[format_cell(c, col.kind, pm, missing) for c, col in zip(row, self.columns)] for row in self.rows]


def format_number(value: float, kind: str) -> str:
    if kind == "ratio":
        return f"{value:.2f}"
    if kind == "delta":
        return f"{value:+.1f}"
    if kind in ("pct", "ms"):
        return f"{value:.1f}"
    if kind in ("err", "frac"):
        return f"{value:.3f}"
    if kind == "sig":
        return f"{value:.{sig_decimals(value)}f}"
    return f"{value:g}"


def sig_decimals(value: float) -> int:
    """Decimals for at least 4 significant digits and at least one decimal."""
    if value == 0 or not math.isfinite(value):
        return 1
    return max(1, 3 - math.floor(math.log10(abs(value))))


def format_cell(cell: Cell, kind: str, pm: str = "±", missing: str = "–") -> str:
    """A cell as text: a `Stat` as "mean", "mean ± half-width" of a symmetric 95 % interval, or
    "mean [low, high]" (bounds with the mean's decimals); a delta gets "*" when significant."""
    if isinstance(cell, str):
        return cell
    if cell.mean is None:
        return missing
    text = format_number(cell.mean, kind)
    spread = cell.spread
    if spread is not None:
        if spread.half is not None and kind != "delta":
            text = f"{text} {pm} {_bound(spread.half, cell.mean, kind)}"
        else:
            text = f"{text} [{_bound(spread.low, cell.mean, kind)}, {_bound(spread.high, cell.mean, kind)}]"
        if kind == "delta" and cell.significant:
            text += " *"
    return text


def _bound(value: float, mean: float, kind: str) -> str:
    if kind == "sig":
        return f"{value:.{sig_decimals(mean)}f}"
    return format_number(value, kind)
