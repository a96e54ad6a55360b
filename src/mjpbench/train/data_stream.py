"""The order and form in which training samples reach a training loop: shuffled epochs (or
class-balanced CBGS epochs for detection) and, when the preset asks, a global augmentation per
sample. Every draw comes from the loop's own generator, whose state the loop checkpoints, so a
resumed stage sees exactly the samples and transforms an uninterrupted one would."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mjpbench.data.augment import GlobalAugment, class_balanced_indices, draw_transform, transform_sample
from mjpbench.data.sample import Sample
from mjpbench.presets import TrainConfig


class TrainingStream:
    def __init__(self, data: Sequence[Sample], cfg: TrainConfig, task: str) -> None:
        self.data = data
        self.augment = GlobalAugment() if cfg.augment else None
        # CBGS balances detection classes; a SceneDataset reads its class sets once for every
        # stage and finetuning that shares it.
        self.class_sets = _class_sets(data) if cfg.class_balanced and task == "det" else None

    def epoch(self, rng: np.random.Generator) -> list[int]:
        """The next epoch's sample indices, shuffled."""
        if self.class_sets is None:
            return rng.permutation(len(self.data)).tolist()
        return rng.permutation(class_balanced_indices(self.class_sets, rng)).tolist()

    def samples(self, indices: Sequence[int], rng: np.random.Generator,
                positions: Sequence[int] | None = None) -> list[Sample]:
        """The samples at `indices` (only those at `positions` of the list, e.g. this process's
        share of a global batch), each under its own random global transform when augmenting.
        A transform is drawn for every index whichever are kept, so all processes stay in step."""
        transforms = None if self.augment is None else [draw_transform(rng, self.augment) for _ in indices]
        keep = range(len(indices)) if positions is None else positions
        out = []
        for k in keep:
            sample = self.data[indices[k]]
            out.append(sample if transforms is None else transform_sample(sample, transforms[k]))
        return out


def _class_sets(data: Sequence[Sample]) -> list[set[str]]:
    box_classes = getattr(data, "box_classes", None)
    if callable(box_classes):
        return box_classes()
    return [set(data[i].boxes.names) for i in range(len(data))]
