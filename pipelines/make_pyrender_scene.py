"""A multi-view scene made by another renderer (pyrender, OpenGL through OSMesa), for the benchmarks.

The project's own renderer (``pmatch_sfm/synthetic/rendering.py``) makes the training pairs and the bundled
scene, so scenes from it flatter the matcher trained on them. This script renders a courtyard of
textured boxes and walls with pyrender instead: OpenGL rasterisation with mipmapped textures,
directional and point lights and shading, none of which the project's renderer does. It writes
``images/*.jpg`` and ``cameras.json`` (per image: the 3x3 intrinsics ``K`` and the world-to-camera
``R``, ``t`` in COLMAP's convention), from which :mod:`pmatch_sfm.benchmarks.data` builds the
ground-truth model. The output is committed (``pipelines/data/pyrender_courtyard``), so the
benchmarks need neither pyrender nor OSMesa; to make it again:

    apt-get install -y libosmesa6 mate-backgrounds
    python -m venv /tmp/render && /tmp/render/bin/pip install pyrender trimesh opencv-python-headless
    /tmp/render/bin/pip install --no-deps pyopengl==3.1.7     # pyrender's pinned 3.1.0 lacks OSMesa contexts
    /tmp/render/bin/python pipelines/make_pyrender_scene.py TEXTURES -o pipelines/data/pyrender_courtyard

where ``TEXTURES`` holds the photos of the benchmark split of ``pmatch_sfm/training/photos.py``
(never trained on) as PNG files, each downscaled to a long side of 1024: ``Storm``,
``GreenMeadow``, ``Wood`` and ``RainDrops`` (Debian's ``mate-backgrounds``, nature) and
scikit-image's ``rocket``, ``chelsea`` and ``coffee``. The script imports nothing of the
package, so it runs in that separate environment.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import pyrender  # noqa: E402
import trimesh  # noqa: E402

SIZE = (480, 640)  # (H, W)
FOCAL = 600.0
VIEWS = 12


def quad(corners: np.ndarray, texture: np.ndarray, repeat: float = 1.0) -> pyrender.Mesh:
    """A textured rectangle; ``corners (4, 3)`` are the texture's bottom-left, bottom-right, top-right, top-left."""
    uv = np.array([[0, 0], [repeat, 0], [repeat, repeat], [0, repeat]], float)
    mesh = trimesh.Trimesh(corners, [[0, 1, 2], [0, 2, 3]], process=False,
                           visual=trimesh.visual.TextureVisuals(uv=uv, image=_pil(texture)))
    return pyrender.Mesh.from_trimesh(mesh, smooth=False)


def _pil(image: np.ndarray):
    from PIL import Image
    return Image.fromarray(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))


def box(centre: tuple[float, float, float], size: tuple[float, float, float], texture: np.ndarray) -> list:
    """The four sides and the top of a box standing on the ground (z up)."""
    (x, y, z), (a, b, c) = centre, (s / 2 for s in size)
    bottom = [(x - a, y - b), (x + a, y - b), (x + a, y + b), (x - a, y + b)]
    faces = []
    for i in range(4):
        (x0, y0), (x1, y1) = bottom[i], bottom[(i + 1) % 4]
        faces.append(quad(np.array([[x0, y0, z - c], [x1, y1, z - c], [x1, y1, z + c], [x0, y0, z + c]]), texture))
    faces.append(quad(np.array([[x - a, y - b, z + c], [x + a, y - b, z + c], [x + a, y + b, z + c],
                                [x - a, y + b, z + c]]), texture))
    return faces


def camera_to_world(centre: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The 4x4 OpenGL camera-to-world pose (looking down -z, y up) at ``centre`` looking at ``target``."""
    back = centre - target
    back /= np.linalg.norm(back)
    right = np.cross([0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([right, np.cross(back, right), back], axis=1)
    pose[:3, 3] = centre
    return pose


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("textures", type=Path)
    parser.add_argument("-o", "--output", type=Path, required=True)
    args = parser.parse_args()
    tex = {p.stem: cv2.imread(str(p)) for p in args.textures.glob("*.png")}
    scene = pyrender.Scene(ambient_light=[0.35, 0.35, 0.35], bg_color=[0.6, 0.7, 0.8, 1.0])
    meshes = [quad(np.array([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]], float), tex["Wood"], 3.0),
              quad(np.array([[-5, 3, 0], [5, 3, 0], [5, 3, 3], [-5, 3, 3]], float), tex["Storm"], 2.0),
              quad(np.array([[-3.5, 2.9, 0.3], [-0.5, 2.9, 0.3], [-0.5, 2.9, 2.5], [-3.5, 2.9, 2.5]], float),
                   tex["RainDrops"]),
              quad(np.array([[0.5, 2.9, 0.4], [3.5, 2.9, 0.4], [3.5, 2.9, 2.4], [0.5, 2.9, 2.4]], float),
                   tex["chelsea"]),
              quad(np.array([[-4, -3, 0], [-4, 3, 0], [-4, 3, 2], [-4, -3, 2]], float), tex["GreenMeadow"], 2.0)]
    meshes += box((-1.5, 0.5, 0.5), (1.0, 1.0, 1.0), tex["RainDrops"])
    meshes += box((1.2, 1.0, 0.6), (0.8, 1.4, 1.2), tex["rocket"])
    meshes += box((0.2, -1.0, 0.35), (1.2, 0.7, 0.7), tex["coffee"])
    meshes += box((2.5, -0.8, 0.25), (0.5, 0.5, 0.5), tex["chelsea"])
    for mesh in meshes:
        scene.add(mesh)
    scene.add(pyrender.DirectionalLight(intensity=2.5), pose=camera_to_world(np.array([3.0, -4.0, 6.0]), np.zeros(3)))
    scene.add(pyrender.PointLight(intensity=20.0), pose=camera_to_world(np.array([-2.0, -2.0, 3.0]), np.zeros(3)))
    renderer = pyrender.OffscreenRenderer(SIZE[1], SIZE[0])
    camera = pyrender.IntrinsicsCamera(fx=FOCAL, fy=FOCAL, cx=SIZE[1] / 2, cy=SIZE[0] / 2, znear=0.05, zfar=50)
    node = scene.add(camera, pose=np.eye(4))
    K = np.array([[FOCAL, 0, SIZE[1] / 2], [0, FOCAL, SIZE[0] / 2], [0, 0, 1.0]])
    (args.output / "images").mkdir(parents=True, exist_ok=True)
    cameras = {}
    target = np.array([0.0, 0.8, 0.7])
    for index in range(VIEWS):
        angle = np.deg2rad(-145 + 110 * index / (VIEWS - 1))
        centre = np.array([5.5 * np.cos(angle), 0.8 + 5.5 * np.sin(angle), 1.6 + 0.3 * np.sin(3 * angle)])
        pose = camera_to_world(centre, target)
        scene.set_pose(node, pose)
        colour, _ = renderer.render(scene)
        name = f"view_{index:02d}.jpg"
        cv2.imwrite(str(args.output / "images" / name), cv2.cvtColor(colour, cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_JPEG_QUALITY, 92])
        rotation = (pose[:3, :3] @ np.diag([1.0, -1.0, -1.0])).T  # OpenGL camera -> COLMAP's (+z ahead, y down)
        cameras[name] = {"K": K.tolist(), "R": rotation.tolist(), "t": (-rotation @ centre).tolist()}
    (args.output / "cameras.json").write_text(json.dumps(cameras, indent=1))


if __name__ == "__main__":
    main()
