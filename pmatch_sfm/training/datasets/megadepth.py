"""MegaDepth pairs from LoFTR's or DKM's scene-info files."""

from __future__ import annotations

from pathlib import Path

import cv2
import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from ...images import load_image
from .depth_pairs import View, cover_and_crop, pair_sample
from .numpy_files import load_npy, load_npz


class MegaDepthPairs(Dataset):
    """MegaDepth pairs from scene-info files.

    LoFTR's (``.npz`` with ``pair_infos``) and DKM's (``.npy`` dict with ``pairs``/``overlaps``)
    layouts are read. Poses are world-to-camera 4x4 matrices; depth files are HDF5 with a
    ``depth`` dataset.

    Args:
        root: dataset root the scene info's ``image_paths`` and ``depth_paths`` are relative to.
        scene_infos: one or more scene-info files.
        size: training ``(H, W)``.
        overlap: keep pairs whose overlap score lies in this open interval.
    """

    def __init__(self, root: Path, scene_infos: list[Path], size: tuple[int, int],
                 overlap: tuple[float, float] = (0.1, 0.7)) -> None:
        self.root, self.size = Path(root), size
        self.scenes, self.pairs = [], []
        for path in scene_infos:
            info = _read_scene_info(Path(path))
            scene = len(self.scenes)
            self.scenes.append(info)
            for (i, j), score in info["pairs"]:
                if overlap[0] < score < overlap[1]:
                    self.pairs.append((scene, int(i), int(j)))
        if not self.pairs:
            raise ValueError(f"no MegaDepth pairs with overlap in {overlap} in {len(scene_infos)} scene info file(s)")

    def __len__(self) -> int:
        return len(self.pairs)

    def _view(self, info: dict, index: int) -> View:
        image = load_image(self.root / str(info["image_paths"][index]))
        with h5py.File(self.root / str(info["depth_paths"][index]), "r") as f:
            depth = np.asarray(f["depth"], dtype=np.float32)
        if depth.shape != image.shape[:2]:
            depth = cv2.resize(depth, (image.shape[1], image.shape[0]), interpolation=cv2.INTER_NEAREST)
        return cover_and_crop(image, depth, np.asarray(info["intrinsics"][index], float), self.size)

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        scene, i, j = self.pairs[k]
        info = self.scenes[scene]
        poses = info["poses"]
        T_0to1 = np.asarray(poses[j], float) @ np.linalg.inv(np.asarray(poses[i], float))
        return pair_sample(self._view(info, i), self._view(info, j), T_0to1)


def _read_scene_info(path: Path, need_depth: bool = True) -> dict:
    """Reads a LoFTR ``.npz`` / DKM ``.npy`` scene info.

    It holds image and depth paths, intrinsics, world-to-camera 4x4 poses and ``pairs``
    ``((i, j), overlap)``; ``need_depth=False`` accepts files without depth. Its object arrays
    are unpickled without running code (:mod:`.numpy_files`): a file naming code to run is a
    ``ValueError``.
    """
    if not path.is_file():
        raise FileNotFoundError(f"scene info not found: {path}")
    if path.suffix == ".npz":
        data = load_npz(path)
        pairs = [((int(p[0][0]), int(p[0][1])), float(p[1])) for p in data["pair_infos"]]
    elif path.suffix == ".npy":
        data = load_npy(path).item()
        pairs = [((int(a), int(b)), float(o)) for (a, b), o in zip(data["pairs"], data["overlaps"], strict=True)]
    else:
        raise ValueError(f"{path}: expected a LoFTR .npz or DKM .npy scene info file")
    required = ("image_paths", "depth_paths", "intrinsics", "poses") if need_depth else ("image_paths", "intrinsics",
                                                                                         "poses")
    missing = [k for k in required if k not in data]
    if missing:
        raise ValueError(f"{path} lacks {missing}")
    return {"image_paths": data["image_paths"], "depth_paths": data["depth_paths"] if "depth_paths" in data else None,
            "intrinsics": data["intrinsics"], "poses": data["poses"], "pairs": pairs}


def megadepth_pose_pairs(root: Path, scene_infos: list[Path]) -> list[tuple[Path, Path, np.ndarray, np.ndarray,
                                                                             np.ndarray, np.ndarray]]:
    """Evaluation pairs of MegaDepth scene infos (e.g. LoFTR's MegaDepth-1500 test set).

    Returns ``(image0, image1, K0, K1, R, t)`` per pair with ``x1 = R x0 + t`` (camera 0 to 1).
    """
    out = []
    for path in scene_infos:
        info = _read_scene_info(Path(path), need_depth=False)
        for (i, j), _ in info["pairs"]:
            relative = np.asarray(info["poses"][j], float) @ np.linalg.inv(np.asarray(info["poses"][i], float))
            out.append((Path(root) / str(info["image_paths"][i]), Path(root) / str(info["image_paths"][j]),
                        np.asarray(info["intrinsics"][i], float), np.asarray(info["intrinsics"][j], float),
                        relative[:3, :3], relative[:3, 3]))
    return out
