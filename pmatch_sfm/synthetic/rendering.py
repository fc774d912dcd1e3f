"""Rendered 3-D scenes textured with photos: rooms, boxes, free planes, and occlusion-rich clutter.

A scene is a list of textured surfaces: rectangles (optionally cut out by an alpha mask: fences,
leaves), spheres and open cylinders (tubes, poles, wires). A view is rendered by casting every
pixel's ray onto every surface (for a plane this is exactly its homography) and keeping the
nearest hit (the depth test), so that the ground truth is exact: depth, surface id, warp to any
other view and co-visibility (the other view sees the same surface at the same depth there).

Training draws pairs from these scenes (:mod:`pmatch_sfm.synthetic.planar_scenes`); the synthetic
COLMAP scenes of :mod:`pmatch_sfm.synthetic.colmap_scenes` and the benchmarks render them too.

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
    """A textured planar rectangle ``centre + s * axis_u + t * axis_v``, ``|s| <= half_u``, ``|t| <= half_v``.

    ``alpha``, if given, is an ``(h, w)`` bool mask over the texture: where it is ``False`` the
    rectangle is a hole (rays pass through it).
    """

    centre: np.ndarray
    axis_u: np.ndarray
    axis_v: np.ndarray
    half_u: float
    half_v: float
    texture: np.ndarray  # (h, w, 3) uint8 RGB, u along columns, v along rows
    alpha: np.ndarray | None = None
    planar = True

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

    def hit(self, rays: np.ndarray, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camera depth ``(...)`` of each ray's hit (``inf``: none) and its texture coordinates in [0, 1]."""
        # Ray-plane intersection in the plane's frame: depth lam, then in-plane coordinates (s, t).
        along = rays @ np.stack([self.normal, self.axis_u, self.axis_v]).T
        offset = origin - self.centre
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = -(offset @ self.normal) / along[..., 0]  # camera depth, as rays have z_cam = 1
        s = offset @ self.axis_u + lam * along[..., 1]
        t = offset @ self.axis_v + lam * along[..., 2]
        inside = (lam > 1e-3) & (np.abs(s) <= self.half_u) & (np.abs(t) <= self.half_v)
        u, v = (s + self.half_u) / (2 * self.half_u), (t + self.half_v) / (2 * self.half_v)
        if self.alpha is not None:
            inside &= _mask_at(self.alpha, u, v)
        return np.where(inside, lam, np.inf), u, v


@dataclass(frozen=True)
class Sphere:
    """A textured sphere; its texture is an equirectangular map in the frame ``(axis_u, axis_v, u x v)``."""

    centre: np.ndarray
    radius: float
    axis_u: np.ndarray
    axis_v: np.ndarray
    texture: np.ndarray
    planar = False

    @cached_property
    def corners(self) -> np.ndarray:
        """The corners ``(8, 3)`` of a box around the sphere."""
        return self.centre + self.radius * _cube_signs()

    def hit(self, rays: np.ndarray, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camera depth ``(...)`` of each ray's nearest hit (``inf``: none) and its texture coordinates."""
        offset = origin - self.centre
        a, b = np.einsum("...i,...i->...", rays, rays), rays @ offset
        disc = b * b - a * (offset @ offset - self.radius**2)
        with np.errstate(invalid="ignore"):
            lam = (-b - np.sqrt(disc)) / a
        point = (offset + lam[..., None] * rays) / self.radius
        frame = np.stack([self.axis_u, self.axis_v, np.cross(self.axis_u, self.axis_v)])
        x, y, z = np.moveaxis(point @ frame.T, -1, 0)
        u = np.arctan2(y, x) / (2 * np.pi) + 0.5
        v = np.arccos(np.clip(z, -1.0, 1.0)) / np.pi
        return np.where((disc >= 0) & (lam > 1e-3), lam, np.inf), u, v


@dataclass(frozen=True)
class Cylinder:
    """An open textured cylinder (a tube, a pole, a wire): its inside is visible through its ends.

    Axis ``axis`` (unit) through ``centre``, ``|height| <= half_height``; ``axis_u`` is a unit
    vector orthogonal to the axis where the texture's u coordinate starts.
    """

    centre: np.ndarray
    axis: np.ndarray
    radius: float
    half_height: float
    axis_u: np.ndarray
    texture: np.ndarray
    planar = False

    @cached_property
    def corners(self) -> np.ndarray:
        """The corners ``(8, 3)`` of a box around the cylinder."""
        frame = np.stack([self.axis_u * self.radius, np.cross(self.axis, self.axis_u) * self.radius,
                          self.axis * self.half_height])
        return self.centre + _cube_signs() @ frame

    def hit(self, rays: np.ndarray, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camera depth ``(...)`` of each ray's nearest hit, outer or inner wall (``inf``: none), and texture coords."""
        offset = origin - self.centre
        ray_along, offset_along = rays @ self.axis, offset @ self.axis
        ray_across = rays - ray_along[..., None] * self.axis
        offset_across = offset - offset_along * self.axis
        a, b = np.einsum("...i,...i->...", ray_across, ray_across), ray_across @ offset_across
        disc = b * b - a * (offset_across @ offset_across - self.radius**2)
        lam, height = np.full(rays.shape[:-1], np.inf), np.zeros(rays.shape[:-1])
        with np.errstate(divide="ignore", invalid="ignore"):
            for sign in (1.0, -1.0):  # the near wall, then the far one (seen through an open end)
                root = (-b - sign * np.sqrt(disc)) / a
                root_height = offset_along + root * ray_along
                take = (disc >= 0) & (root > 1e-3) & (np.abs(root_height) <= self.half_height) & ~np.isfinite(lam)
                lam[take], height[take] = root[take], root_height[take]
        point = offset + np.where(np.isfinite(lam), lam, 0.0)[..., None] * rays
        angle = np.arctan2(point @ np.cross(self.axis, self.axis_u), point @ self.axis_u)
        return lam, angle / (2 * np.pi) + 0.5, (height + self.half_height) / (2 * self.half_height)


Surface = Rectangle | Sphere | Cylinder


def _cube_signs() -> np.ndarray:
    """The eight ``(+-1, +-1, +-1)`` sign triples ``(8, 3)``."""
    return np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])


def _mask_at(mask: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The ``(h, w)`` bool ``mask`` at texture coordinates ``u, v`` in [0, 1] (nearest texel; outside: False)."""
    h, w = mask.shape
    with np.errstate(invalid="ignore"):
        cols, rows = np.nan_to_num(u * w, nan=-1.0), np.nan_to_num(v * h, nan=-1.0)
    inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
    return inside & mask[np.clip(rows.astype(np.int64), 0, h - 1), np.clip(cols.astype(np.int64), 0, w - 1)]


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

    ``image (H,W,3)`` uint8, ``depth (H,W)`` (inf where empty), ``surface (H,W)`` int index of
    the surface seen (-1 where empty), ``points (H,W,3)`` world points of the pixel centres.
    """

    camera: Camera
    image: np.ndarray
    depth: np.ndarray
    surface: np.ndarray
    points: np.ndarray


def _pixel_rays(camera: Camera) -> np.ndarray:
    """World directions ``(H, W, 3)`` of the pixel-centre rays, scaled to unit camera depth."""
    h, w = camera.size
    xs, ys = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    pixels = np.stack([xs, ys, np.ones((h, w))], axis=-1)
    return (pixels @ np.linalg.inv(camera.K).T) @ camera.R  # = R^T K^-1 x, pixel-wise


def _screen_window(corners: np.ndarray, camera: Camera) -> tuple[slice, slice] | None:
    """Rows and columns of the pixels whose centre rays can hit a surface inside the hull of ``corners``.

    That is the bounding box of the projected ``(N, 3)`` corners (one pixel wider on each side,
    against rounding) if they lie wholly in front of the camera, the whole image if they reach
    behind the camera, and ``None`` if they project outside the image.
    """
    h, w = camera.size
    cam = corners @ camera.R.T + camera.t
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


def render(surfaces: list[Surface], camera: Camera, textured: bool = True) -> View:
    """Ray-cast the surfaces into ``camera`` with a depth test.

    With ``textured=False`` only the geometry is rendered and the image stays black. Each
    surface is tested only against the pixels of its :func:`_screen_window`.
    """
    h, w = camera.size
    rays, origin = _pixel_rays(camera), camera.centre
    depth = np.full((h, w), np.inf)
    surface_id = np.full((h, w), -1, np.int64)
    coords = np.zeros((h, w, 2))
    windows = [_screen_window(surface.corners, camera) for surface in surfaces]
    for index, (surface, window) in enumerate(zip(surfaces, windows, strict=True)):
        if window is None:
            continue
        lam, u, v = surface.hit(rays[window], origin)
        window_depth, window_id, window_coords = depth[window], surface_id[window], coords[window]  # views
        nearer = lam < window_depth
        window_depth[nearer], window_id[nearer] = lam[nearer], index
        tex_h, tex_w = surface.texture.shape[:2]
        window_coords[nearer, 0] = u[nearer] * tex_w - 0.5
        window_coords[nearer, 1] = v[nearer] * tex_h - 0.5
    image = np.zeros((h, w, 3), np.uint8)
    maps = coords.astype(np.float32)
    for index, (surface, window) in enumerate(zip(surfaces, windows, strict=True) if textured else []):
        mask = None if window is None else surface_id[window] == index
        if mask is not None and mask.any():
            map_x, map_y = (np.ascontiguousarray(maps[window][..., i]) for i in range(2))
            sampled = cv2.remap(surface.texture, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
            image[window][mask] = sampled[mask]
    with np.errstate(invalid="ignore"):
        points = np.where(np.isfinite(depth)[..., None], origin + depth[..., None] * rays, np.nan)
    return View(camera, image, depth, surface_id, points)


def project(camera: Camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates ``(..., 2)`` and camera depth ``(...)`` of world points ``(..., 3)``."""
    with np.errstate(divide="ignore", invalid="ignore"):
        cam = points @ camera.R.T + camera.t
        pixels = (cam @ camera.K.T)[..., :2] / cam[..., 2:3]
    return pixels, cam[..., 2]


def correspondence(source: View, target: View, depth_tolerance: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Pixels ``(H,W,2)`` in ``target`` of each ``source`` pixel centre, and co-visibility ``(H,W)``.

    Co-visible: the point projects inside the target image, in front of it, onto the same surface,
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
    same_surface = target.surface[row, col] == source.surface
    with np.errstate(invalid="ignore"):
        consistent = np.abs(target_depth - z) < depth_tolerance * np.abs(z)
    return np.nan_to_num(pixels), inside & same_surface & consistent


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


def _sphere(photos, rng, centre, radius) -> Sphere:
    u, v = _frame(rng.normal(size=3), rng)
    return Sphere(np.asarray(centre, float), float(radius), u, v, _texture(photos, rng, 2.0))


def _cylinder(photos, rng, centre, axis, radius, half_height) -> Cylinder:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    u, _ = _frame(axis, rng)
    aspect = float(np.clip(np.pi * radius / half_height, 1 / 16, 16))  # circumference / height
    return Cylinder(np.asarray(centre, float), axis, float(radius), float(half_height), u,
                    _texture(photos, rng, aspect))


def _fence(photos, rng, centre, normal, half_u, half_v) -> Rectangle:
    """A grid of bars (a fence, a grille): a rectangle whose alpha keeps thin rows and columns."""
    rect = _rect(photos, rng, centre, normal, half_u, half_v)
    h, w = rect.texture.shape[:2]
    period = int(rng.integers(12, 40))
    width = max(2, int(period * rng.uniform(0.12, 0.35)))
    rows, cols = np.arange(h)[:, None] % period < width, np.arange(w)[None, :] % period < width
    alpha = (rows | cols) if rng.random() < 0.6 else np.broadcast_to(cols, (h, w)).copy()
    return Rectangle(rect.centre, rect.axis_u, rect.axis_v, rect.half_u, rect.half_v, rect.texture, alpha)


def _leaf(photos, rng, centre, size) -> Rectangle:
    """A leaf-like sprite: a small rectangle cut out to a few overlapping ellipses."""
    rect = _rect(photos, rng, centre, rng.normal(size=3) + np.array([0, 0, -2.0]), size, size)
    h, w = rect.texture.shape[:2]
    alpha = np.zeros((h, w), np.uint8)
    for _ in range(int(rng.integers(1, 4))):
        axes = (int(w * rng.uniform(0.15, 0.45)), int(h * rng.uniform(0.1, 0.3)))
        centre_px = (int(w * rng.uniform(0.3, 0.7)), int(h * rng.uniform(0.3, 0.7)))
        cv2.ellipse(alpha, centre_px, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    return Rectangle(rect.centre, rect.axis_u, rect.axis_v, rect.half_u, rect.half_v, rect.texture, alpha > 0)


def _clutter(photos, rng) -> list[Surface]:
    """Curved, thin and cut-out objects in front of a textured floor and back wall."""
    surfaces: list[Surface] = [_rect(photos, rng, [0, -1.0, 0], [0, 1, 0], 12, 12),
                               _rect(photos, rng, [0, 3.0, rng.uniform(6, 10)], [0, 0, -1], 12, 5)]

    def spot(z_low=0.0, z_high=4.0):
        return np.array([rng.uniform(-3, 3), rng.uniform(-1, 2.5), rng.uniform(z_low, z_high)])
    for _ in range(int(rng.integers(1, 4))):  # balls, on the floor or in the air
        radius = rng.uniform(0.25, 0.9)
        centre = spot()
        centre[1] = max(centre[1], -1.0 + radius)
        surfaces.append(_sphere(photos, rng, centre, radius))
    for _ in range(int(rng.integers(0, 3))):  # open tubes: their inside is self-occluded
        surfaces.append(_cylinder(photos, rng, spot(), rng.normal(size=3), rng.uniform(0.25, 0.6),
                                  rng.uniform(0.3, 1.0)))
    for _ in range(int(rng.integers(2, 6))):  # poles
        centre = spot()
        surfaces.append(_cylinder(photos, rng, [centre[0], 1.0, centre[2]], [rng.normal(0, 0.15), 1, 0],
                                  rng.uniform(0.03, 0.12), 2.5))
    for _ in range(int(rng.integers(1, 4))):  # wires
        surfaces.append(_cylinder(photos, rng, spot(), [1, rng.normal(0, 0.2), rng.normal(0, 0.3)],
                                  rng.uniform(0.008, 0.03), 5.0))
    if rng.random() < 0.5:
        surfaces.append(_fence(photos, rng, spot(0.0, 3.0), np.array([0, 0, -1.0]) + rng.normal(0, 0.3, 3),
                               rng.uniform(1.0, 2.5), rng.uniform(0.6, 1.5)))
    for _ in range(int(rng.integers(3, 11))):
        surfaces.append(_leaf(photos, rng, spot(), rng.uniform(0.1, 0.35)))
    for _ in range(int(rng.integers(0, 3))):
        size = rng.uniform(0.3, 0.8, 3)
        surfaces += _box_faces(photos, rng, np.array([rng.uniform(-3, 3), -1.0 + size[1], rng.uniform(0, 4)]), size)
    return surfaces


@dataclass(frozen=True)
class Scene:
    """Surfaces plus the axis-aligned box ``[camera_low, camera_high]`` cameras must stay in."""

    surfaces: list[Surface]
    camera_low: np.ndarray
    camera_high: np.ndarray


SCENE_KINDS = ("room", "boxes", "planes", "clutter", "courtyard")
"""Every scene kind :func:`sample_scene` draws."""


def sample_scene(photos: list[np.ndarray], rng: np.random.Generator, kind: str | None = None) -> Scene:
    """A random scene of one of :data:`SCENE_KINDS`.

    ``None`` picks one of ``room``, ``boxes`` and ``planes`` (the piecewise-planar kinds).
    ``clutter`` puts curved, thin and cut-out objects (balls, open tubes, poles, wires, a fence,
    leaves, boxes) in front of a floor and a back wall: occlusion boundaries everywhere.
    ``courtyard``, boxes clustered around the origin inside four walls, is made for cameras on a
    full circle around it. World y points up; the scene is arranged around the origin, where
    cameras from :func:`sample_cameras` look.
    """
    kind = kind or str(rng.choice(["room", "boxes", "planes"]))
    rects: list[Surface] = []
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
    elif kind == "clutter":
        rects = _clutter(photos, rng)
        low, high = np.array([-11.0, -0.5, -11.0]), np.array([11.0, 6.0, -0.8])
    else:
        raise ValueError(f"unknown scene kind {kind!r}; use one of {', '.join(SCENE_KINDS)}")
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
