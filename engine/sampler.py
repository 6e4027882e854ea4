"""Deterministic, resumable batches for iteration-based training.

The run is one endless stream of sample positions: position ``p`` falls in epoch
``p // n`` and takes the ``p % n``-th entry of that epoch's permutation (seeded by run seed
and epoch), with augmentation seed derived from ``p``. Step ``s`` of a world of ``W`` ranks
with global batch ``B`` covers positions ``s*B .. s*B + B - 1``; rank ``r`` takes its
``B / W`` consecutive ones. Starting at any step therefore reproduces exactly the batches an
uninterrupted run would see there, on any number of data-loader workers.
"""

from __future__ import annotations

from collections.abc import Iterator

import torch
from torch.utils.data import Sampler


class StepSampler(Sampler[tuple[int, int]]):
    """Yields ``(dataset index, augmentation seed)`` for this rank from ``start_step`` on, forever."""

    def __init__(
        self,
        num_items: int,
        global_batch: int,
        rank: int = 0,
        world_size: int = 1,
        seed: int = 0,
        start_step: int = 0,
    ) -> None:
        if num_items < 1:
            raise ValueError("the training set is empty")
        if global_batch % world_size:
            raise ValueError(f"batch_size: {global_batch} does not split over {world_size} processes")
        self.num_items = num_items
        self.global_batch = global_batch
        self.local_batch = global_batch // world_size
        self.rank = rank
        self.seed = seed
        self.start_step = start_step

    def _permutation(self, epoch: int) -> torch.Tensor:
        generator = torch.Generator().manual_seed(self.seed * 100_003 + epoch)
        return torch.randperm(self.num_items, generator=generator)

    def __iter__(self) -> Iterator[tuple[int, int]]:
        step = self.start_step
        epoch, perm = -1, torch.empty(0, dtype=torch.long)
        while True:
            first = step * self.global_batch + self.rank * self.local_batch
            for position in range(first, first + self.local_batch):
                if position // self.num_items != epoch:
                    epoch = position // self.num_items
                    perm = self._permutation(epoch)
                yield int(perm[position % self.num_items]), (self.seed * 1_000_003 + position) % 2**31
            step += 1
