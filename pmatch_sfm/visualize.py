"""Pictures of matching results (OpenCV drawing; RGB uint8 arrays in and out)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from .model.result import MatchResult, SparseMatches


def colormap(values: np.ndarray) -> np.ndarray:
    """Turbo colours ``(..., 3)`` RGB uint8 of values in [0, 1]."""
    scaled = np.clip(values * 255.0, 0, 255).astype(np.uint8).reshape(-1, 1)
    return cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO)[:, 0, ::-1].reshape(*values.shape, 3)


def draw_matches(image0: np.ndarray, image1: np.ndarray, matches: SparseMatches,
                 max_lines: int = 400, seed: int = 0) -> np.ndarray:
    """Side-by-side RGB picture with up to ``max_lines`` matches coloured by certainty."""
    h = max(image0.shape[0], image1.shape[0])
    canvas = np.zeros((h, image0.shape[1] + image1.shape[1], 3), np.uint8)
    canvas[:image0.shape[0], :image0.shape[1]] = image0
    canvas[:image1.shape[0], image0.shape[1]:] = image1
    count = len(matches)
    pick = np.random.default_rng(seed).permutation(count)[:max_lines] if count > max_lines else np.arange(count)
    colours = colormap(matches.scores.numpy()[pick])
    offset = np.array([image0.shape[1], 0.0])
    for p0, p1, colour in zip(matches.keypoints0.numpy()[pick], matches.keypoints1.numpy()[pick], colours, strict=True):
        # COLMAP pixel convention -> OpenCV integer pixel centres: subtract 0.5.
        a = tuple(int(round(v)) for v in p0 - 0.5)
        b = tuple(int(round(v)) for v in p1 - 0.5 + offset)
        cv2.line(canvas, a, b, tuple(int(c) for c in colour), 1, cv2.LINE_AA)
        cv2.circle(canvas, a, 2, tuple(int(c) for c in colour), -1, cv2.LINE_AA)
        cv2.circle(canvas, b, 2, tuple(int(c) for c in colour), -1, cv2.LINE_AA)
    return canvas


def certainty_picture(result: MatchResult) -> np.ndarray:
    """Turbo-coloured certainty of image 0 -> 1 (and 1 -> 0 beside it when symmetric)."""
    maps = [result.certainty0to1[0]]
    if result.symmetric:
        maps.append(result.certainty1to0[0])
    pictures = [colormap(m.cpu().numpy()) for m in maps]
    h = max(p.shape[0] for p in pictures)
    return np.concatenate([np.pad(p, ((0, h - p.shape[0]), (0, 0), (0, 0))) for p in pictures], axis=1)


def warped_support(image1: np.ndarray, result: MatchResult) -> np.ndarray:
    """Image 1 resampled into image 0's working frame by the warp, faded by certainty."""
    support = torch.from_numpy(image1).permute(2, 0, 1)[None].float() / 255.0
    warp = result.warp0to1[:1].cpu()
    warped = F.grid_sample(support, warp, mode="bilinear", align_corners=False)[0]
    warped = warped * result.certainty0to1[:1].cpu()
    return (warped.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)


def save_rgb(path: str | Path, image: np.ndarray) -> Path:
    """Write an RGB uint8 array as PNG or JPEG (by suffix)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.ascontiguousarray(image[..., ::-1])):
        raise OSError(f"could not write {path}")
    return path
