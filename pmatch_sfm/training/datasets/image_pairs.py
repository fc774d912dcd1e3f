"""Pairs from a pairs file without ground truth, for pMIM."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from ...images import load_image, rgb_to_tensor
from .depth_pairs import cover_and_crop


class ImagePairList(Dataset):
    """Pairs from a ``pairs.txt`` (``name0 name1`` per line, names relative to ``image_root``).

    No ground truth: for pMIM, which needs none. The ground-truth fields are present (nothing
    valid, nothing known) so that these pairs batch with supervised ones.
    """

    def __init__(self, pairs_txt: Path, image_root: Path, size: tuple[int, int]) -> None:
        if not Path(pairs_txt).is_file():
            raise FileNotFoundError(f"pairs file not found: {pairs_txt}")
        self.root, self.size = Path(image_root), size
        self.pairs = []
        for number, line in enumerate(Path(pairs_txt).read_text().splitlines(), start=1):
            fields = line.split()
            if not fields or fields[0].startswith("#"):
                continue
            if len(fields) < 2:
                raise ValueError(f"{pairs_txt}:{number}: expected 'name0 name1', got {line!r}")
            self.pairs.append((fields[0], fields[1]))
        if not self.pairs:
            raise ValueError(f"{pairs_txt} lists no pairs")

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        views = [cover_and_crop(load_image(self.root / name), np.zeros((1, 1), np.float32), np.eye(3), self.size)
                 for name in self.pairs[k]]
        h, w = self.size
        sample = {f"image{i}": rgb_to_tensor(v.image)
                  for i, v in enumerate(views)}
        for key in ("warp0to1", "warp1to0"):
            sample[key] = torch.zeros(h, w, 2)
        for i in (0, 1):
            sample[f"valid{i}"] = torch.zeros(h, w, dtype=torch.bool)
            sample[f"known{i}"] = torch.zeros(h, w, dtype=torch.bool)
            sample[f"plane{i}"] = torch.full((h, w), -1, dtype=torch.int64)
        return sample
