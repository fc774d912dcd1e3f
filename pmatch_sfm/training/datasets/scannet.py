"""ScanNet pairs in LoFTR's layout (index ``.npz`` files and intrinsics)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from ...images import load_image
from .depth_pairs import View, cover_and_crop, pair_sample


def scannet_pose_pairs(root: Path, index: Path, intrinsics: Path) -> list[tuple[Path, Path, np.ndarray, np.ndarray,
                                                                               np.ndarray, np.ndarray]]:
    """Evaluation pairs of a LoFTR ScanNet index (e.g. ScanNet-1500), as :func:`megadepth_pose_pairs`.

    Intrinsics refer to the stored colour images; poses are camera-to-world ``pose/{frame}.txt``.
    """
    for path in (index, intrinsics):
        if not Path(path).is_file():
            raise FileNotFoundError(f"ScanNet index file not found: {path}")
    names, calibration = np.load(index)["name"], dict(np.load(intrinsics))
    out = []
    for scene_id, sub, f0, f1 in (tuple(int(v) for v in row) for row in names):
        scene = Path(root) / f"scene{scene_id:04d}_{sub:02d}"
        pose0, pose1 = (np.loadtxt(scene / "pose" / f"{f}.txt") for f in (f0, f1))
        relative = np.linalg.inv(pose1) @ pose0
        k = np.asarray(calibration[scene.name], float)
        out.append((scene / "color" / f"{f0}.jpg", scene / "color" / f"{f1}.jpg", k, k, relative[:3, :3],
                    relative[:3, 3]))
    return out


class ScanNetPairs(Dataset):
    """ScanNet pairs in the LoFTR layout.

    Args:
        root: folder with ``scene{XXXX}_{YY}/color/{frame}.jpg``, ``depth/{frame}.png`` (uint16,
            millimetres) and ``pose/{frame}.txt`` (camera-to-world 4x4).
        index: LoFTR scene-data ``.npz`` whose ``name`` rows are ``(scene, sub, frame0, frame1)``.
        intrinsics: ``.npz`` mapping ``scene{XXXX}_{YY}`` to the 3x3 colour intrinsics of the
            stored colour images.
        size: training ``(H, W)``.
    """

    def __init__(self, root: Path, index: Path, intrinsics: Path, size: tuple[int, int]) -> None:
        self.root, self.size = Path(root), size
        for path in (index, intrinsics):
            if not Path(path).is_file():
                raise FileNotFoundError(f"ScanNet index file not found: {path}")
        self.names = np.load(index)["name"]
        self.intrinsics = dict(np.load(intrinsics))

    def __len__(self) -> int:
        return len(self.names)

    def _view(self, scene: str, frame: int) -> tuple[View, np.ndarray]:
        folder = self.root / scene
        image = load_image(folder / "color" / f"{frame}.jpg")
        depth_raw = cv2.imread(str(folder / "depth" / f"{frame}.png"), cv2.IMREAD_UNCHANGED)
        if depth_raw is None:
            raise FileNotFoundError(f"depth not found or unreadable: {folder / 'depth' / f'{frame}.png'}")
        depth = depth_raw.astype(np.float32) / 1000.0
        K = np.asarray(self.intrinsics[scene], float).copy()
        if depth.shape != image.shape[:2]:  # intrinsics refer to the colour image: scale it to the depth map
            sy, sx = depth.shape[0] / image.shape[0], depth.shape[1] / image.shape[1]
            image = cv2.resize(image, (depth.shape[1], depth.shape[0]), interpolation=cv2.INTER_AREA)
            K = np.diag([sx, sy, 1.0]) @ K
        cam_to_world = np.loadtxt(folder / "pose" / f"{frame}.txt")
        return cover_and_crop(image, depth, K, self.size), cam_to_world

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        scene_id, sub, f0, f1 = (int(v) for v in self.names[k])
        scene = f"scene{scene_id:04d}_{sub:02d}"
        (view0, pose0), (view1, pose1) = self._view(scene, f0), self._view(scene, f1)
        return pair_sample(view0, view1, np.linalg.inv(pose1) @ pose0)


