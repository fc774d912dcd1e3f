"""Pairs from a user's COLMAP model (and its dense depth maps, where present)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from ...colmap_files import check_model_files
from ...coordinates import pixels_to_normalized
from ...images import load_image
from .depth_pairs import View, cover_and_crop, pair_sample


def read_colmap_array(path: Path) -> np.ndarray:
    """A COLMAP dense array file (``stereo/depth_maps/*.bin``): ``(H, W)`` or ``(H, W, C)`` float32."""
    with open(path, "rb") as f:
        header = b""
        while header.count(b"&") < 3:
            char = f.read(1)
            if not char:
                raise ValueError(f"{path} is not a COLMAP array file (no 'W&H&C&' header)")
            header += char
        width, height, channels = (int(v) for v in header.split(b"&")[:3])
        data = np.fromfile(f, dtype=np.float32)
    if data.size != width * height * channels:
        raise ValueError(f"{path}: header says {width}x{height}x{channels}, file holds {data.size} values")
    return np.transpose(data.reshape((width, height, channels), order="F"), (1, 0, 2)).squeeze()


def write_colmap_array(path: Path, array: np.ndarray) -> None:
    """Write an ``(H, W)`` or ``(H, W, C)`` array in COLMAP's dense array format."""
    array = np.asarray(array, np.float32)
    array3 = array[..., None] if array.ndim == 2 else array
    height, width, channels = array3.shape
    with open(path, "wb") as f:
        f.write(f"{width}&{height}&{channels}&".encode())
        np.transpose(array3, (1, 0, 2)).reshape(-1, order="F").tofile(f)


class ColmapPairs(Dataset):
    """Pairs from a COLMAP model: a user's own scene for finetuning.

    Pairs are the registered images sharing at least ``min_shared`` 3-D points, at most
    ``max_pairs_per_image`` best partners per image. Supervision is dense where ``depth_dir``
    holds COLMAP depth maps (``{name}.geometric.bin``), otherwise at the model's track
    observations only (a valid pixel per shared 3-D point). The model should be undistorted
    (PINHOLE-like cameras): lens distortion is ignored.
    """

    def __init__(self, model_dir: Path, image_dir: Path, size: tuple[int, int], depth_dir: Path | None = None,
                 min_shared: int = 30, max_pairs_per_image: int = 5) -> None:
        import pycolmap  # after cv2 (imported above): the other order breaks cv2's PNG writer

        if not Path(model_dir).is_dir():
            raise FileNotFoundError(f"COLMAP model folder not found: {model_dir}")
        check_model_files(model_dir)
        self.model = pycolmap.Reconstruction(str(model_dir))
        self.image_dir, self.size, self.depth_dir = Path(image_dir), size, depth_dir
        shared: dict[tuple[int, int], int] = {}
        for point in self.model.points3D.values():
            ids = sorted({e.image_id for e in point.track.elements})
            for a in range(len(ids)):
                for b in range(a + 1, len(ids)):
                    shared[(ids[a], ids[b])] = shared.get((ids[a], ids[b]), 0) + 1
        chosen: set[tuple[int, int]] = set()
        for image_id in self.model.images:
            partners = sorted(((n, pair) for pair, n in shared.items() if image_id in pair and n >= min_shared),
                              reverse=True)
            chosen.update(pair for _, pair in partners[:max_pairs_per_image])
        self.pairs = sorted(chosen)
        if not self.pairs:
            raise ValueError(f"no image pairs of {model_dir} share {min_shared} or more 3-D points")

    def __len__(self) -> int:
        return len(self.pairs)

    def _view(self, image_id: int) -> View:
        image = self.model.images[image_id]
        camera = self.model.cameras[image.camera_id]
        rgb = load_image(self.image_dir / image.name)
        K = np.asarray(camera.calibration_matrix(), float)
        if (rgb.shape[1], rgb.shape[0]) != (camera.width, camera.height):
            K = np.diag([rgb.shape[1] / camera.width, rgb.shape[0] / camera.height, 1.0]) @ K
        depth = np.zeros(rgb.shape[:2], np.float32)
        if self.depth_dir is not None:
            depth = read_colmap_array(Path(self.depth_dir) / f"{image.name}.geometric.bin")
            if depth.shape != rgb.shape[:2]:
                depth = cv2.resize(depth, (rgb.shape[1], rgb.shape[0]), interpolation=cv2.INTER_NEAREST)
        return cover_and_crop(rgb, depth, K, self.size)

    def _pose(self, image_id: int) -> np.ndarray:
        pose = np.eye(4)
        pose[:3] = self.model.images[image_id].cam_from_world().matrix()
        return pose

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        id0, id1 = self.pairs[k]
        view0, view1 = self._view(id0), self._view(id1)
        T_0to1 = self._pose(id1) @ np.linalg.inv(self._pose(id0))
        sample = pair_sample(view0, view1, T_0to1)
        if self.depth_dir is None:
            self._sparse_truth(sample, id0, id1, view0, view1)
        return sample

    def _sparse_truth(self, sample: dict[str, torch.Tensor], id0: int, id1: int, view0: View, view1: View) -> None:
        """Supervision at the shared track observations, at every stride.

        At stride ``s`` the cell holding an observation maps to the other observation, shifted by
        the observation's offset from the cell centre; only those cells are known (valid).
        """
        def observations(image_id: int, view: View) -> dict[int, np.ndarray]:
            image = self.model.images[image_id]
            camera = self.model.cameras[image.camera_id]
            # Observations are in the model camera's pixels; the view's transform expects the file's.
            to_file = np.diag([view.file_size[1] / camera.width, view.file_size[0] / camera.height, 1.0])
            return {p.point3D_id: (view.to_view @ to_file @ np.append(np.asarray(p.xy, float), 1.0))[:2]
                    for p in image.points2D if p.has_point3D()}

        obs0, obs1 = observations(id0, view0), observations(id1, view1)
        common = sorted(set(obs0) & set(obs1))
        h, w = self.size
        for side, (src, dst) in enumerate(((obs0, obs1), (obs1, obs0))):
            key = "0to1" if side == 0 else "1to0"
            for scale in (1, 2, 4, 8):
                hs, ws = h // scale, w // scale
                warp = np.zeros((hs, ws, 2))
                valid = np.zeros((hs, ws), bool)
                for pid in common:
                    p, q = src[pid], dst[pid]
                    col, row = int(np.floor(p[0] / scale)), int(np.floor(p[1] / scale))
                    if 0 <= col < ws and 0 <= row < hs and 0 <= q[0] < w and 0 <= q[1] < h:
                        warp[row, col] = q + (np.array([col + 0.5, row + 0.5]) * scale - p)
                        valid[row, col] = True
                suffix = "" if scale == 1 else f"@{scale}"
                sample[f"warp{key}{suffix}"] = pixels_to_normalized(torch.from_numpy(warp), (h, w)).float()
                sample[f"valid{side}{suffix}"] = torch.from_numpy(valid)
                sample[f"known{side}{suffix}"] = torch.from_numpy(valid.copy())
                sample[f"plane{side}{suffix}"] = torch.full((hs, ws), -1, dtype=torch.int64)


