"""Global image descriptors from the PMatch encoder, for retrieval pairs and localization.

The descriptor of an image is the generalised-mean (GeM, p = 3) pooling of the encoder's
stride-8 and stride-4 features at a low working resolution, each L2-normalised and concatenated.
It needs no extra weights and works offline; it is a coarse appearance signature, good enough to
rank overlapping views of one scene, not a landmark-retrieval model.

Descriptors are cached in an HDF5 file, one dataset per image (the percent-escaped name), so that
localization reuses those of the model's images.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path

import h5py
import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from ..images import image_to_tensor, load_image, resize, working_size
from ..matching.h5 import image_key
from ..model.pmatch import PMatch

RETRIEVAL_SIZE = 320
"""Long side of the resolution descriptors are computed at."""


def gem(features: torch.Tensor, p: float = 3.0) -> torch.Tensor:
    """Generalised-mean pooling ``(B, C, H, W) -> (B, C)``, L2-normalised."""
    pooled = features.clamp(min=1e-6).pow(p).mean(dim=(2, 3)).pow(1.0 / p)
    return F.normalize(pooled, dim=1)


@torch.inference_mode()
def image_descriptor(model: PMatch, image: np.ndarray) -> np.ndarray:
    """The ``(D,)`` float32 descriptor of one ``(H, W, 3)`` image."""
    tensor = image_to_tensor(image)[None]
    tensor = resize(tensor, working_size(tuple(tensor.shape[-2:]), RETRIEVAL_SIZE)).to(model.device)
    pyramid = model.encode(tensor)
    parts = [gem(F.relu(pyramid[stride].float())) for stride in (8, 4)]
    return F.normalize(torch.cat(parts, dim=1), dim=1)[0].cpu().numpy().astype(np.float32)


def model_signature(model: PMatch) -> str:
    """A hash of the model's weights: descriptors cached for other weights are not reused."""
    digest = hashlib.sha1()
    for name, tensor in sorted(model.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


def global_descriptors(model: PMatch, image_root: Path, names: Sequence[str], cache: Path | None = None,
                       progress: bool = True) -> np.ndarray:
    """Descriptors ``(n, D)`` of ``names`` (relative to ``image_root``), computed once into ``cache``.

    A cache written with other weights is replaced.
    """
    stored: dict[str, np.ndarray] = {}
    signature = model_signature(model)
    if cache is not None and cache.exists():
        with h5py.File(cache, "r") as f:
            if f.attrs.get("model") == signature:
                stored = {key: f[key][()] for key in f}
        if not stored:
            cache.unlink()
    if cache is not None and not cache.exists():
        with h5py.File(cache, "w") as f:
            f.attrs["model"] = signature
    todo = [name for name in names if image_key(name) not in stored]
    for name in tqdm(todo, desc="global descriptors", unit="image", disable=not progress or not todo):
        # Images of an image set or a model, whose size was checked when the set was read.
        stored[image_key(name)] = image_descriptor(model, load_image(image_root / name, max_pixels=None))
        if cache is not None:
            with h5py.File(cache, "a") as f:
                f.create_dataset(image_key(name), data=stored[image_key(name)])
    return np.stack([stored[image_key(name)] for name in names])
