"""Readers for real datasets: MegaDepth and ScanNet (LoFTR/DKM layouts) and a user's COLMAP model.

Every reader returns training pairs in the layout of the synthetic data engine (``image0``,
``image1``, ``warp0to1``, ``warp1to0``, ``valid0``, ``valid1``, ``plane0``, ``plane1``) at one
fixed ``size``: images are scaled to cover it and centre-cropped (never stretched) and the
intrinsics follow. Dense ground truth comes from depth maps (a pixel is valid when its depth,
moved into the other view, agrees with the depth there within 5%), computed at the pixel centres
of every model stride (keys with an ``@{s}`` suffix) so that no coarse warp is interpolated across
a depth edge. Real data carries no plane labels: plane ids come from the depth-based co-planarity
rule of the supplement (:func:`coplanarity.plane_segments`), for the homography loss.

Conventions: ``T_0to1`` maps view-0 camera coordinates to view-1's (4x4); pixel coordinates have
the top-left pixel centre at (0.5, 0.5).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from ..coordinates import pixels_to_normalized
from ..images import load_image, rgb_to_tensor
from .coplanarity import plane_segments
from .supervision import SCALES


def camera_points(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera coordinates ``(H, W, 3)`` of the pixel centres of a depth map ``(H, W)``.

    NaN where the depth is missing (0 or not finite).
    """
    h, w = depth.shape
    xs, ys = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rays = np.stack([xs, ys, np.ones_like(xs)], -1) @ np.linalg.inv(K).T
    with np.errstate(invalid="ignore"):
        known = np.isfinite(depth) & (depth > 0)
    return np.where(known[..., None], rays * np.where(known, depth, 0.0)[..., None], np.nan)


def warp_from_depth(depth0: np.ndarray, depth1: np.ndarray, K0: np.ndarray, K1: np.ndarray, T_0to1: np.ndarray,
                    tolerance: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """View-1 pixels ``(H0, W0, 2)`` of view 0's pixel centres and their validity ``(H0, W0)``.

    Depth 0 (or non-finite) marks missing depth. Valid: depth in both views, in front of view 1,
    inside it, and ``|depth1(x1) - z1| < tolerance * z1`` (nearest sample).
    """
    h1, w1 = depth1.shape
    cam1 = camera_points(depth0, K0) @ T_0to1[:3, :3].T + T_0to1[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        pixels = (cam1 @ K1.T)[..., :2] / cam1[..., 2:3]
    z1 = cam1[..., 2]
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(pixels).all(-1) & (z1 > 0)
    ok &= (pixels[..., 0] >= 0) & (pixels[..., 0] < w1) & (pixels[..., 1] >= 0) & (pixels[..., 1] < h1)
    col = np.clip(np.nan_to_num(pixels[..., 0]).astype(np.int64), 0, w1 - 1)
    row = np.clip(np.nan_to_num(pixels[..., 1]).astype(np.int64), 0, h1 - 1)
    sampled = depth1[row, col]
    with np.errstate(invalid="ignore"):
        ok &= (sampled > 0) & (np.abs(sampled - z1) < tolerance * z1)
    return np.nan_to_num(pixels), ok


@dataclass(frozen=True)
class View:
    """One image with depth and camera, already at the training size.

    ``to_view`` (3x3) maps homogeneous pixels of the original image to this view's pixels.
    """

    image: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float, 0 = missing
    K: np.ndarray  # 3x3
    to_view: np.ndarray
    file_size: tuple[int, int]  # (H, W) of the original image


def cover_and_crop(image: np.ndarray, depth: np.ndarray, K: np.ndarray, size: tuple[int, int]) -> View:
    """Scale ``image`` (and ``depth``, nearest) to cover ``size``, centre-crop, adjust ``K``."""
    h, w = size
    old_h, old_w = image.shape[:2]
    scale = max(w / old_w, h / old_h)
    new_w, new_h = max(w, round(old_w * scale)), max(h, round(old_h * scale))
    image = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    depth = cv2.resize(depth.astype(np.float32), (new_w, new_h), interpolation=cv2.INTER_NEAREST)
    x0, y0 = (new_w - w) // 2, (new_h - h) // 2
    # Pixel coordinates (edge-based, COLMAP convention) scale exactly by new/old size per axis.
    to_view = np.array([[new_w / old_w, 0, -x0], [0, new_h / old_h, -y0], [0, 0, 1.0]])
    return View(image[y0:y0 + h, x0:x0 + w], depth[y0:y0 + h, x0:x0 + w], to_view @ K, to_view, (old_h, old_w))


def depth_at_cell_centres(depth: np.ndarray, stride: int, tolerance: float = 0.05) -> np.ndarray:
    """Depth ``(H // s, W // s)`` at the centres of the cells of an even ``stride`` s.

    A cell centre is the corner shared by four pixels; its depth interpolates theirs in inverse
    depth (exact on a plane) when all four are known and agree within ``tolerance``, else it is 0
    (missing): a centre on a depth edge belongs to neither surface.
    """
    hs, ws = depth.shape[0] // stride, depth.shape[1] // stride
    half = stride // 2
    corners = np.stack([depth[half - 1 + dy::stride, half - 1 + dx::stride][:hs, :ws]
                        for dy in (0, 1) for dx in (0, 1)])
    with np.errstate(invalid="ignore", divide="ignore"):
        known = (np.isfinite(corners) & (corners > 0)).all(0)
        low, high = corners.min(0), corners.max(0)
        known &= high < (1 + tolerance) * low
        centre = 1.0 / (1.0 / corners).mean(0)
    return np.where(known, centre, 0.0).astype(np.float32)


def pair_sample(view0: View, view1: View, T_0to1: np.ndarray) -> dict[str, torch.Tensor]:
    """The training dict of two views with known relative pose, with truth at every stride.

    At stride ``s`` the truth of cell ``(i, j)`` comes from the depth at its centre
    (:func:`depth_at_cell_centres`) and takes the plane id of the full-resolution pixel
    ``(s i + s // 2, s j + s // 2)``, one of the four that meet there; targets are checked
    against the other view's full-resolution depth map.
    """
    size = view0.image.shape[:2]
    sample = {"image0": rgb_to_tensor(view0.image), "image1": rgb_to_tensor(view1.image)}
    for side, (source, target, T) in enumerate(((view0, view1, T_0to1), (view1, view0, np.linalg.inv(T_0to1)))):
        direction = "0to1" if side == 0 else "1to0"
        full_pixels, full_valid = warp_from_depth(source.depth, target.depth, source.K, target.K, T)
        planes = plane_segments(camera_points(source.depth, source.K), full_pixels, full_valid, source.K, target.K,
                                T[:3, :3], T[:3, 3])
        for stride in SCALES:
            if stride == 1:
                pixels, valid, suffix = full_pixels, full_valid, ""
            else:
                K = np.diag([1.0 / stride, 1.0 / stride, 1.0]) @ source.K
                pixels, valid = warp_from_depth(depth_at_cell_centres(source.depth, stride), target.depth, K,
                                                target.K, T)
                suffix = f"@{stride}"
            centres = planes[stride // 2::stride, stride // 2::stride][:size[0] // stride, :size[1] // stride]
            sample[f"warp{direction}{suffix}"] = pixels_to_normalized(torch.from_numpy(pixels), size).float()
            sample[f"valid{side}{suffix}"] = torch.from_numpy(valid)
            sample[f"plane{side}{suffix}"] = torch.from_numpy(np.ascontiguousarray(centres))
    return sample


# ---------------------------------------------------------------------------------- MegaDepth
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
    ``((i, j), overlap)``; ``need_depth=False`` accepts files without depth.
    """
    if not path.is_file():
        raise FileNotFoundError(f"scene info not found: {path}")
    if path.suffix == ".npz":
        data = np.load(path, allow_pickle=True)
        pairs = [((int(p[0][0]), int(p[0][1])), float(p[1])) for p in data["pair_infos"]]
    elif path.suffix == ".npy":
        data = np.load(path, allow_pickle=True).item()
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


# ----------------------------------------------------------------------------------- ScanNet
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


# ------------------------------------------------------------------------------- COLMAP model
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


# ------------------------------------------------------------------------- image pairs only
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


DATASET_SPECS = ("megadepth:ROOT:INFO[,INFO...]", "scannet:ROOT:INDEX:INTRINSICS", "colmap:MODEL:IMAGES[:DEPTHS]",
                 "pairs:PAIRS_TXT:IMAGES")


def open_dataset(spec: str, size: tuple[int, int]) -> Dataset:
    """A real dataset from a spec string, one of :data:`DATASET_SPECS`."""
    kind, _, rest = spec.partition(":")
    parts = rest.split(":") if rest else []
    try:
        if kind == "megadepth" and len(parts) == 2:
            return MegaDepthPairs(Path(parts[0]), [Path(p) for p in parts[1].split(",")], size)
        if kind == "scannet" and len(parts) == 3:
            return ScanNetPairs(Path(parts[0]), Path(parts[1]), Path(parts[2]), size)
        if kind == "colmap" and len(parts) in (2, 3):
            return ColmapPairs(Path(parts[0]), Path(parts[1]), size, Path(parts[2]) if len(parts) == 3 else None)
        if kind == "pairs" and len(parts) == 2:
            return ImagePairList(Path(parts[0]), Path(parts[1]), size)
    except IndexError as error:  # pragma: no cover - defensive
        raise ValueError(f"bad dataset spec {spec!r}") from error
    raise ValueError(f"bad dataset spec {spec!r}; use one of {list(DATASET_SPECS)}")
