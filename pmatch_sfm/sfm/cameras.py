"""Cameras as users write them: one spelling, one parser, one formatter, checked against the images.

A camera is written ``MODEL WIDTH HEIGHT params...`` (COLMAP's model names and parameter order,
as in hloc's query intrinsics files): ``localize --camera`` and ``--intrinsics`` lines use it.
``reconstruct`` gives the model and the size separately (``--camera-model``, the images), so its
``--camera-params`` are the parameters alone, comma-separated. Between stages cameras are
``pycolmap.Camera`` objects.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import cv2  # noqa: F401  (before pycolmap: the other order makes cv2's PNG writes abort)
import numpy as np
import pycolmap

CAMERA_MODELS = tuple(name for name in pycolmap.CameraModelId.__members__ if name != "INVALID")
"""COLMAP's camera model names."""


def check_model_name(model: str, where: str) -> None:
    """Raise ``ValueError`` naming ``where`` unless ``model`` is one of :data:`CAMERA_MODELS`."""
    if model not in CAMERA_MODELS:
        raise ValueError(f"{where}: unknown camera model {model!r}; use one of COLMAP's: {', '.join(CAMERA_MODELS)}")


def check_camera_params(camera: pycolmap.Camera, values: Sequence[float], where: str) -> None:
    """Raise ``ValueError`` unless ``values`` are usable parameters of ``camera``'s model.

    Args:
        camera: a camera of the model (its own parameters are not looked at).
        values: the parameters, in COLMAP's order for that model.
        where: where they come from (an option, ``file:line``), for the message.

    Raises:
        ValueError: the wrong number of parameters, a parameter that is not finite, or a focal
            length that is not positive.
    """
    if len(values) != len(camera.params):
        raise ValueError(f"{where}: {camera.model.name} takes {len(camera.params)} parameters "
                         f"({camera.params_info}), got {len(values)}")
    if not all(math.isfinite(v) for v in values) or any(values[i] <= 0 for i in camera.focal_length_idxs()):
        raise ValueError(f"{where}: camera parameters must be finite and focal lengths positive "
                         f"({camera.params_info}), got {', '.join(f'{v:g}' for v in values)}")


def parse_params(model: str, text: str, where: str = "--camera-params") -> list[float]:
    """The comma-separated parameters ``text`` of a camera ``model``, checked (see :func:`check_camera_params`).

    Raises:
        ValueError: naming ``where``: an unknown model, a value that is not a number, or
            parameters that the model cannot use.
    """
    check_model_name(model, where)
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(f"{where}: camera parameters must be comma-separated numbers, got {text!r}") from None
    check_camera_params(pycolmap.Camera.create_from_model_name(0, model, 1.0, 1, 1), values, where)
    return values


def parse_camera(text: str | Sequence[str], where: str = "camera") -> pycolmap.Camera:
    """A camera from its spelling ``MODEL WIDTH HEIGHT params...``.

    Args:
        text: e.g. ``"PINHOLE 640 480 500 500 320 240"``, or those fields as a list.
        where: where it comes from, for the messages (an option or ``file:line``).

    Returns:
        The camera, with id 0.

    Raises:
        ValueError: naming ``where``: too few fields, an unknown model, a size that is not two
            positive integers, a wrong number of parameters, a parameter that is not a finite
            number, or a focal length that is not positive.
    """
    fields = text.split() if isinstance(text, str) else list(text)
    spelled = " ".join(fields)
    if len(fields) < 3:
        raise ValueError(f"{where}: expected 'MODEL WIDTH HEIGHT params...', got {spelled!r}")
    check_model_name(fields[0], where)
    try:
        width, height = int(fields[1]), int(fields[2])
        values = np.array([float(p) for p in fields[3:]], np.float64)
    except ValueError:
        raise ValueError(f"{where}: expected 'MODEL WIDTH HEIGHT params...' with an integer size and numeric "
                         f"parameters, got {spelled!r}") from None
    if width < 1 or height < 1:
        raise ValueError(f"{where}: the image size must be positive, got {width}x{height}")
    camera = pycolmap.Camera.create_from_model_name(0, fields[0], 1.0, width, height)
    check_camera_params(camera, values, where)
    camera.params = values
    return camera


def format_camera(camera: pycolmap.Camera) -> str:
    """The spelling ``MODEL WIDTH HEIGHT params...`` of a camera (the inverse of :func:`parse_camera`)."""
    return " ".join([camera.model.name, str(camera.width), str(camera.height)] + [f"{p:.9g}" for p in camera.params])


def check_camera_size(camera: pycolmap.Camera, size: tuple[int, int], where: str, image: str) -> None:
    """Raise ``ValueError`` unless ``camera`` has the size ``(H, W)`` of ``image``; the message names both."""
    height, width = size
    if (camera.width, camera.height) != (width, height):
        raise ValueError(f"{where}: the camera of {image} is {camera.width}x{camera.height} but the "
                         f"image is {width}x{height}; give the camera of the image at its stored size")


def read_intrinsics(path: Path) -> dict[str, pycolmap.Camera]:
    """Cameras by image name from a file of ``name MODEL WIDTH HEIGHT params...`` lines (hloc's format).

    Empty lines and lines starting with ``#`` are skipped.

    Raises:
        FileNotFoundError: no such file.
        ValueError: naming the line: too few fields, or a camera :func:`parse_camera` refuses.
    """
    if not Path(path).is_file():
        raise FileNotFoundError(f"intrinsics file not found: {path}")
    cameras = {}
    for number, line in enumerate(Path(path).read_text().splitlines(), start=1):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        where = f"{path}:{number}"
        if len(fields) < 5:
            raise ValueError(f"{where}: expected 'name MODEL WIDTH HEIGHT params...', got {line!r}")
        cameras[fields[0]] = parse_camera(fields[1:], where)
    return cameras
