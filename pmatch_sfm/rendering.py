"""Rendered piecewise-planar 3-D scenes: rooms, boxes and free planes textured with photos.

A scene is a list of textured rectangles. A view is rendered by casting every pixel's ray onto
every rectangle (for a plane this is exactly its homography) and keeping the nearest hit (the
depth test), so that the ground truth is exact: depth, normal, plane id, warp to any other view
and co-visibility (the other view sees the same plane at the same depth there).

Training draws pairs from these scenes (:mod:`pmatch_sfm.training.planar_scenes`); the synthetic
COLMAP scenes of :mod:`pmatch_sfm.sfm.synthetic` and the benchmarks render them too.

Conventions: world-to-camera poses ``x_cam = R X + t`` (COLMAP), pinhole intrinsics ``K``,
pixel coordinates with the top-left pixel centre at (0.5, 0.5).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np


@dataclass(frozen=True)
class Rectangle:
    """A textured planar rectangle ``centre + s * axis_u + t * axis_v``, ``|s| <= half_u``, ``|t| <= half_v``."""

    centre: np.ndarray
    axis_u: np.ndarray
    axis_v: np.ndarray
    half_u: float
    half_v: float
    texture: np.ndarray  # (h, w, 3) uint8 RGB, u along columns, v along rows

    @cached_property
    def normal(self) -> np.ndarray:
        """The (unnormalised) normal ``axis_u x axis_v`` ``(3,)``."""
        return np.cross(self.axis_u, self.axis_v)

    @cached_property
    def corners(self) -> np.ndarray:
        """The four corners ``(4, 3)`` in world coordinates."""
        signs = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])
        return (self.centre + signs[:, :1] * self.half_u * self.axis_u
                + signs[:, 1:] * self.half_v * self.axis_v)


@dataclass(frozen=True)
class Camera:
    """Pinhole camera: intrinsics ``K`` (3x3), world-to-camera ``R`` (3x3) and ``t`` (3,), size ``(H, W)``."""

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    size: tuple[int, int]

    @property
    def centre(self) -> np.ndarray:
        """The camera centre ``(3,)`` in world coordinates."""
        return -self.R.T @ self.t


@dataclass(frozen=True)
class View:
    """A rendered view with its exact geometry.

    ``image (H,W,3)`` uint8, ``depth (H,W)`` (inf where empty), ``plane (H,W)`` int (-1 where
    empty), ``points (H,W,3)`` world points of the pixel centres.
    """

    camera: Camera
    image: np.ndarray
    depth: np.ndarray
    plane: np.ndarray
    points: np.ndarray


def _pixel_rays(camera: Camera) -> np.ndarray:
    """World directions ``(H, W, 3)`` of the pixel-centre rays, scaled to unit camera depth."""
    h, w = camera.size
    xs, ys = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    pixels = np.stack([xs, ys, np.ones((h, w))], axis=-1)
    return (pixels @ np.linalg.inv(camera.K).T) @ camera.R  # = R^T K^-1 x, pixel-wise


def _screen_window(rect: Rectangle, camera: Camera) -> tuple[slice, slice] | None:
    """Rows and columns of the pixels whose centre rays can hit ``rect``.

    That is the bounding box of its projected corners (one pixel wider on each side, against
    rounding) if it lies wholly in front of the camera, the whole image if it reaches behind the
    camera, and ``None`` if it projects outside the image.
    """
    h, w = camera.size
    cam = rect.corners @ camera.R.T + camera.t
    if (cam[:, 2] <= 1e-3).any():
        return slice(0, h), slice(0, w)
    pixels = (cam @ camera.K.T)[:, :2] / cam[:, 2:]
    low, high = pixels.min(0), pixels.max(0)
    # Pixel i's centre is i + 0.5: keep the columns (rows) whose centre lies in [low, high].
    c0, r0 = (max(int(np.floor(v - 0.5)) - 1, 0) for v in low)
    c1, r1 = min(int(np.ceil(high[0] - 0.5)) + 2, w), min(int(np.ceil(high[1] - 0.5)) + 2, h)
    if c0 >= c1 or r0 >= r1:
        return None
    return slice(r0, r1), slice(c0, c1)


def render(rectangles: list[Rectangle], camera: Camera, textured: bool = True) -> View:
    """Ray-cast the rectangles into ``camera`` with a depth test.

    With ``textured=False`` only the geometry is rendered and the image stays black. Each
    rectangle is tested only against the pixels of its :func:`_screen_window`.
    """
    h, w = camera.size
    rays, origin = _pixel_rays(camera), camera.centre
    depth = np.full((h, w), np.inf)
    plane = np.full((h, w), -1, np.int64)
    coords = np.zeros((h, w, 2))
    windows = [_screen_window(rect, camera) for rect in rectangles]
    for index, (rect, window) in enumerate(zip(rectangles, windows, strict=True)):
        if window is None:
            continue
        # Ray-plane intersection in the plane's frame: depth lam, then in-plane coordinates (s, t).
        along = rays[window] @ np.stack([rect.normal, rect.axis_u, rect.axis_v]).T  # (h', w', 3)
        offset = origin - rect.centre
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = -(offset @ rect.normal) / along[..., 0]  # camera depth, as rays have z_cam = 1
        s = offset @ rect.axis_u + lam * along[..., 1]
        t = offset @ rect.axis_v + lam * along[..., 2]
        window_depth, window_plane, window_coords = depth[window], plane[window], coords[window]  # views
        inside = (lam > 1e-3) & (np.abs(s) <= rect.half_u) & (np.abs(t) <= rect.half_v) & (lam < window_depth)
        window_depth[inside], window_plane[inside] = lam[inside], index
        tex_h, tex_w = rect.texture.shape[:2]
        window_coords[inside, 0] = (s[inside] + rect.half_u) / (2 * rect.half_u) * tex_w - 0.5
        window_coords[inside, 1] = (t[inside] + rect.half_v) / (2 * rect.half_v) * tex_h - 0.5
    image = np.zeros((h, w, 3), np.uint8)
    maps = coords.astype(np.float32)
    for index, (rect, window) in enumerate(zip(rectangles, windows, strict=True) if textured else []):
        mask = None if window is None else plane[window] == index
        if mask is not None and mask.any():
            map_x, map_y = (np.ascontiguousarray(maps[window][..., i]) for i in range(2))
            sampled = cv2.remap(rect.texture, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
            image[window][mask] = sampled[mask]
    with np.errstate(invalid="ignore"):
        points = np.where(np.isfinite(depth)[..., None], origin + depth[..., None] * rays, np.nan)
    return View(camera, image, depth, plane, points)


def project(camera: Camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates ``(..., 2)`` and camera depth ``(...)`` of world points ``(..., 3)``."""
    with np.errstate(divide="ignore", invalid="ignore"):
        cam = points @ camera.R.T + camera.t
        pixels = (cam @ camera.K.T)[..., :2] / cam[..., 2:3]
    return pixels, cam[..., 2]


def correspondence(source: View, target: View, depth_tolerance: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Pixels ``(H,W,2)`` in ``target`` of each ``source`` pixel centre, and co-visibility ``(H,W)``.

    Co-visible: the point projects inside the target image, in front of it, onto the same plane,
    and the target's depth there agrees within ``depth_tolerance`` (relative).
    """
    pixels, z = project(target.camera, source.points)
    h, w = target.camera.size
    finite = np.isfinite(source.depth) & np.isfinite(pixels).all(-1)
    inside = finite & (z > 1e-3) & (pixels[..., 0] >= 0) & (pixels[..., 0] <= w) & (pixels[..., 1] >= 0) \
        & (pixels[..., 1] <= h)
    col = np.clip(np.nan_to_num(pixels[..., 0]).astype(np.int64), 0, w - 1)
    row = np.clip(np.nan_to_num(pixels[..., 1]).astype(np.int64), 0, h - 1)
    target_depth = target.depth[row, col]
    same_plane = target.plane[row, col] == source.plane
    with np.errstate(invalid="ignore"):
        consistent = np.abs(target_depth - z) < depth_tolerance * np.abs(z)
    return np.nan_to_num(pixels), inside & same_plane & consistent


# ---------------------------------------------------------------------------------------- scenes
def _frame(normal: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Two unit axes spanning the plane orthogonal to ``normal`` (random in-plane rotation)."""
    normal = normal / np.linalg.norm(normal)
    helper = np.array([0.0, 1.0, 0.0]) if abs(normal[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(helper, normal)
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    angle = rng.uniform(0, 2 * np.pi)
    return np.cos(angle) * u + np.sin(angle) * v, -np.sin(angle) * u + np.cos(angle) * v


def _texture(photos: list[np.ndarray], rng: np.random.Generator, aspect: float, side: int = 384) -> np.ndarray:
    """A random crop of a random photo with the given aspect (width / height), ``side`` px long."""
    photo = photos[int(rng.integers(len(photos)))]
    ph, pw = photo.shape[:2]
    crop_w = int(min(pw, ph * aspect) * rng.uniform(0.4, 1.0))
    crop_h = max(8, int(crop_w / aspect))
    crop_w = max(8, crop_w)
    x0, y0 = int(rng.integers(0, pw - crop_w + 1)), int(rng.integers(0, max(ph - crop_h, 0) + 1))
    crop = photo[y0:y0 + crop_h, x0:x0 + crop_w]
    out_w = side if aspect >= 1 else max(8, int(side * aspect))
    out_h = max(8, int(out_w / aspect))
    return cv2.resize(crop, (out_w, out_h), interpolation=cv2.INTER_AREA)


def _rect(photos, rng, centre, normal, half_u, half_v, axes=None) -> Rectangle:
    u, v = axes if axes is not None else _frame(np.asarray(normal, float), rng)
    tex = _texture(photos, rng, half_u / half_v)
    return Rectangle(np.asarray(centre, float), u, v, float(half_u), float(half_v), tex)


def _box_faces(photos, rng, centre, half) -> list[Rectangle]:
    """The six faces of an axis-aligned box with half extents ``half``."""
    faces = []
    for axis in range(3):
        a1, a2 = [a for a in range(3) if a != axis]
        for sign in (-1.0, 1.0):
            normal = np.zeros(3)
            normal[axis] = sign
            u, v, half_u, half_v = np.eye(3)[a1], np.eye(3)[a2], half[a1], half[a2]
            if np.dot(np.cross(u, v), normal) < 0:
                u, v, half_u, half_v = v, u, half_v, half_u
            faces.append(_rect(photos, rng, np.asarray(centre, float) + normal * half[axis], normal,
                               half_u, half_v, axes=(u, v)))
    return faces


def _tiles(photos, rng, centre, axis_u, axis_v, half_u, half_v, tile: float = 3.0) -> list[Rectangle]:
    """A large rectangle as ``tile``-sized squares, each with its own texture (so detail stays sharp)."""
    count_u, count_v = max(1, round(2 * half_u / tile)), max(1, round(2 * half_v / tile))
    step_u, step_v = 2 * half_u / count_u, 2 * half_v / count_v
    tiles = []
    for i in range(count_u):
        for j in range(count_v):
            offset = (-half_u + (i + 0.5) * step_u) * axis_u + (-half_v + (j + 0.5) * step_v) * axis_v
            tiles.append(_rect(photos, rng, centre + offset, np.cross(axis_u, axis_v), step_u / 2, step_v / 2,
                               axes=(axis_u, axis_v)))
    return tiles


@dataclass(frozen=True)
class Scene:
    """Rectangles plus the axis-aligned box ``[camera_low, camera_high]`` cameras must stay in."""

    rectangles: list[Rectangle]
    camera_low: np.ndarray
    camera_high: np.ndarray


def sample_scene(photos: list[np.ndarray], rng: np.random.Generator, kind: str | None = None) -> Scene:
    """A random scene of ``kind`` ``"room"``, ``"boxes"``, ``"planes"`` or ``"courtyard"``.

    ``None`` picks one of the first three (``"courtyard"``, boxes clustered around the origin
    inside four walls, is made for cameras on a full circle around it and is only drawn when
    asked for). World y points up; the scene is arranged around the origin, where cameras from
    :func:`sample_cameras` look.
    """
    kind = kind or str(rng.choice(["room", "boxes", "planes"]))
    rects: list[Rectangle] = []
    if kind == "room":
        half = rng.uniform([5.0, 2.5, 5.0], [8.0, 4.0, 8.0])
        for axis in range(3):
            others = [half[a] for a in range(3) if a != axis]
            for sign in (-1.0, 1.0):  # inner faces, normals into the room
                normal, centre = np.zeros(3), np.zeros(3)
                normal[axis], centre[axis] = -sign, sign * half[axis]
                rects.append(_rect(photos, rng, centre, normal, *others))
        for _ in range(int(rng.integers(1, 4))):
            size = rng.uniform(0.3, 0.9, 3)
            pos = np.array([rng.uniform(-half[0] + 1, half[0] - 1), -half[1] + size[1],
                            rng.uniform(-half[2] + 1, half[2] - 1)])
            rects += _box_faces(photos, rng, pos, size)
        low, high = -half + 0.5, half - 0.5
    elif kind == "boxes":
        rects.append(_rect(photos, rng, [0, -1.0, 0], [0, 1, 0], 12, 12))
        rects.append(_rect(photos, rng, [0, 3.0, 8.0], [0, 0, -1], 12, 5))
        for _ in range(int(rng.integers(3, 7))):
            size = rng.uniform(0.3, 1.2, 3)
            pos = np.array([rng.uniform(-3, 3), -1.0 + size[1], rng.uniform(-3, 4)])
            rects += _box_faces(photos, rng, pos, size)
        low, high = np.array([-11.0, -0.5, -11.0]), np.array([11.0, 6.0, 7.0])
    elif kind == "planes":
        rects.append(_rect(photos, rng, [0, 0, 12.0], [0, 0, -1], 14, 10))
        for _ in range(int(rng.integers(4, 9))):
            normal = np.array([0, 0, -1.0]) + rng.uniform(-0.7, 0.7, 3)
            rects.append(_rect(photos, rng, rng.uniform([-3, -2, -1], [3, 2, 8]), normal,
                               rng.uniform(0.5, 2.0), rng.uniform(0.5, 2.0)))
        low, high = np.array([-8.0, -6.0, -12.0]), np.array([8.0, 6.0, -3.0])
    elif kind == "courtyard":
        rects += _tiles(photos, rng, np.array([0, -1.0, 0]), np.eye(3)[0], np.eye(3)[2], 9.0, 9.0)
        for axis, sign in ((0, 1.0), (0, -1.0), (2, 1.0), (2, -1.0)):
            centre, along = np.array([0.0, 1.5, 0.0]), np.eye(3)[2 - axis]
            centre[axis] = sign * 9.0
            rects += _tiles(photos, rng, centre, along, np.array([0.0, -1.0, 0.0]), 9.0, 2.5)
        for _ in range(int(rng.integers(5, 9))):
            size = rng.uniform(0.25, 0.8, 3)
            radius, angle = rng.uniform(0, 1.8), rng.uniform(0, 2 * np.pi)
            pos = np.array([radius * np.cos(angle), -1.0 + size[1], radius * np.sin(angle)])
            rects += _box_faces(photos, rng, pos, size)
        low, high = np.array([-8.0, -0.5, -8.0]), np.array([8.0, 3.5, 8.0])
    else:
        raise ValueError(f"unknown scene kind {kind!r}; use room, boxes, planes or courtyard")
    return Scene(rects, low, high)


def look_at(centre: np.ndarray, target: np.ndarray, roll: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera ``R, t`` of a camera at ``centre`` looking at ``target`` (y down, z forward)."""
    forward = target - centre
    forward /= np.linalg.norm(forward)
    right = np.cross(np.array([0.0, -1.0, 0.0]), forward)
    if np.linalg.norm(right) < 1e-6:
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rot = np.stack([right, down, forward])
    roll_m = np.array([[np.cos(roll), -np.sin(roll), 0], [np.sin(roll), np.cos(roll), 0], [0, 0, 1]])
    rot = roll_m @ rot
    return rot, -rot @ centre


def sample_cameras(rng: np.random.Generator, scene: Scene, size: tuple[int, int], count: int = 2,
                   max_angle_deg: float = 40.0, max_roll_deg: float = 15.0,
                   radius: tuple[float, float] = (2.0, 5.0)) -> list[Camera]:
    """``count`` cameras around a random target, up to ``max_angle_deg`` apart as seen from it.

    Distances to the target vary within ``radius`` (so scale changes up to its ratio); centres
    are clipped to the scene's camera box.
    """
    h, w = size
    target = rng.uniform([-1.0, -0.5, 0.0], [1.0, 0.5, 3.0])
    base = rng.uniform(-0.5, 0.5, 3) + np.array([0, 0.3, -1.0])
    base /= np.linalg.norm(base)
    cameras = []
    for _ in range(count):
        axis = rng.normal(size=3)
        axis -= axis @ base * base
        axis /= np.linalg.norm(axis)
        angle = np.deg2rad(rng.uniform(0, max_angle_deg))
        direction = base * np.cos(angle) + axis * np.sin(angle)
        centre = np.clip(target + direction * rng.uniform(*radius), scene.camera_low, scene.camera_high)
        rot, t = look_at(centre, target + rng.normal(0, 0.2, 3), np.deg2rad(rng.uniform(-max_roll_deg, max_roll_deg)))
        focal = rng.uniform(0.8, 1.3) * w
        k = np.array([[focal, 0, w / 2], [0, focal, h / 2], [0, 0, 1.0]])
        cameras.append(Camera(k, rot, t, size))
    return cameras


def downscaled(camera: Camera, factor: int) -> Camera:
    """The same camera with an image ``factor`` times smaller (pixel coordinates scale exactly)."""
    scale = np.diag([1.0 / factor, 1.0 / factor, 1.0])
    h, w = camera.size
    return Camera(scale @ camera.K, camera.R, camera.t, (max(1, h // factor), max(1, w // factor)))
