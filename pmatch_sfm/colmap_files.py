"""COLMAP model files checked against their own layout before pycolmap reads them.

pycolmap trusts the counts in a binary model: a file cut short makes it reserve what the header
promises (a ``points3D.bin`` cut in half took 17 GB before failing with ``std::bad_alloc``) or
fail deep inside (``unordered_map::at`` for a cut ``images.bin``). :func:`check_model_files`
walks every record of each file within the bytes the file holds, in time linear in its size,
so that a damaged file is one error that names it.

Binary layout (little endian, as pycolmap 4 writes it): each file starts with its number of
records (uint64), then per record:

* ``rigs.bin``: rig id (uint32), number of sensors (uint32); with at least one sensor the
  reference sensor (type int32, id uint32), then per other sensor its type (int32), id (uint32),
  whether it has a pose (uint8) and if so sensor-from-rig (qw, qx, qy, qz, tx, ty, tz: 7 float64);
* ``cameras.bin``: camera id (uint32), model id (int32), width and height (uint64), then the
  model's parameters (float64, :data:`CAMERA_PARAMETER_COUNTS`);
* ``frames.bin``: frame id and rig id (uint32), rig-from-world (7 float64), number of data ids
  (uint32), then per data id its sensor type (int32), sensor id (uint32) and id (uint64);
* ``images.bin``: image id (uint32), camera-from-world (7 float64), camera id (uint32), the name
  (NUL-terminated), number of 2-D points (uint64), then per point x, y (float64) and its 3-D
  point id (uint64);
* ``points3D.bin``: point id (uint64), x, y, z (float64), r, g, b (uint8), error (float64),
  track length (uint64), then per track element image id and 2-D point index (uint32).

``rigs`` and ``frames`` are optional (models written before COLMAP had rigs). As pycolmap does,
a folder with ``cameras``, ``images`` and ``points3D`` ``.bin`` files is read as binary, else
one with those ``.txt`` files as text. Text files get a cheaper check: each must end with a
line break and hold as many records as its ``# Number of ...: N`` header line says, where it
has one (``images.txt`` has two lines per image, the second one empty for an image without
2-D points).
"""

from __future__ import annotations

import mmap
import re
import struct
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

REQUIRED_PARTS = ("cameras", "images", "points3D")
"""The files every model has, as ``<part>.bin`` or ``<part>.txt``."""

CAMERA_PARAMETER_COUNTS = {0: 3, 1: 4, 2: 4, 3: 5, 4: 8, 5: 8, 6: 12, 7: 5, 8: 4, 9: 5, 10: 12, 11: 16, 12: 4,
                           13: 5, 14: 3, 15: 4, 16: 6, 17: 2}
"""Number of parameters of each COLMAP camera model id (those of pycolmap 4.2.1)."""

_COUNT = struct.Struct("<Q")
_RIG = struct.Struct("<II")  # rig id, number of sensors
_SENSOR = struct.Struct("<8xB")  # type and id skipped, whether a pose follows
_CAMERA = struct.Struct("<4xi16x")  # camera id skipped, model id, width and height skipped
_FRAME = struct.Struct("<64xI")  # ids and pose skipped, number of data ids
_POSE = 7 * 8
_IMAGE_BEFORE_NAME = 4 + _POSE + 4  # image id, pose, camera id
_POINT = struct.Struct("<43xQ")  # id, position, colour and error skipped, track length
_TEXT_COUNT = re.compile(rb"#\s*Number of \w+:\s*(\d+)")


class DamagedModelError(OSError):
    """A COLMAP model file is truncated or damaged; the message names it and says what to do."""


def _damaged(path: Path, detail: str) -> DamagedModelError:
    return DamagedModelError(f"{path} is truncated or damaged ({detail}); write the model again "
                             "or restore the file from a copy")


class _Records:
    """A binary model file's bytes, read in order and never past their end."""

    def __init__(self, data: bytes | mmap.mmap, path: Path) -> None:
        self.data, self.path, self.offset = data, path, 0

    def damaged(self, detail: str) -> DamagedModelError:
        return _damaged(self.path, detail)

    def past_end(self) -> DamagedModelError:
        return self.damaged(f"a record runs past the end of its {len(self.data)} bytes")

    def skip(self, size: int) -> None:
        if self.offset + size > len(self.data):
            raise self.past_end()
        self.offset += size

    def read(self, layout: struct.Struct) -> tuple:
        start = self.offset
        self.skip(layout.size)
        return layout.unpack_from(self.data, start)

    def skip_name(self) -> None:
        end = self.data.find(b"\0", self.offset)
        if end < 0:
            raise self.damaged("an image name runs past the end of the file")
        self.offset = end + 1

    def count(self, smallest_record: int) -> range:
        """The records of the file, after checking that the file can hold as many as it says."""
        (count,) = self.read(_COUNT)
        left = len(self.data) - self.offset
        if count * smallest_record > left:
            raise self.damaged(f"its header says {count} records, which need at least {count * smallest_record} "
                               f"bytes, but {left} follow")
        return range(count)


def _walk_rigs(records: _Records) -> None:
    for _ in records.count(_RIG.size):
        _, sensors = records.read(_RIG)
        if sensors:
            records.skip(8)  # the reference sensor's type and id
        for _ in range(max(sensors - 1, 0)):
            (has_pose,) = records.read(_SENSOR)
            if has_pose:
                records.skip(_POSE)


def _walk_cameras(records: _Records) -> None:
    for _ in records.count(_CAMERA.size + 8 * min(CAMERA_PARAMETER_COUNTS.values())):
        (model_id,) = records.read(_CAMERA)
        if model_id not in CAMERA_PARAMETER_COUNTS:
            raise records.damaged(f"unknown camera model id {model_id}")
        records.skip(8 * CAMERA_PARAMETER_COUNTS[model_id])


def _walk_frames(records: _Records) -> None:
    for _ in records.count(_FRAME.size):
        (data_ids,) = records.read(_FRAME)
        records.skip(16 * data_ids)


def _walk_images(records: _Records) -> None:
    for _ in records.count(_IMAGE_BEFORE_NAME + 1 + _COUNT.size):
        records.skip(_IMAGE_BEFORE_NAME)
        records.skip_name()
        (points,) = records.read(_COUNT)
        records.skip(24 * points)


def _walk_points(records: _Records) -> None:
    # The one walk over millions of records: the cursor's steps are inlined (3x faster).
    data, end, unpack, size = records.data, len(records.data), _POINT.unpack_from, _POINT.size
    points = records.count(size)
    offset = records.offset
    for _ in points:
        if offset + size > end:
            raise records.past_end()
        (track_length,) = unpack(data, offset)
        offset += size + 8 * track_length
    records.skip(offset - records.offset)


_BINARY_WALKS: dict[str, Callable[[_Records], None]] = {
    "rigs.bin": _walk_rigs, "cameras.bin": _walk_cameras, "frames.bin": _walk_frames, "images.bin": _walk_images,
    "points3D.bin": _walk_points}
_TEXT_LINES_PER_RECORD = {"rigs.txt": 1, "cameras.txt": 1, "frames.txt": 1, "images.txt": 2, "points3D.txt": 1}


@contextmanager
def _mapped(path: Path) -> Iterator[bytes | mmap.mmap]:
    """The bytes of ``path``, mapped rather than read (an empty file cannot be mapped)."""
    with path.open("rb") as file:
        if path.stat().st_size == 0:
            yield b""
            return
        with mmap.mmap(file.fileno(), 0, access=mmap.ACCESS_READ) as data:
            yield data


def check_binary_file(path: Path) -> None:
    """Walk the records of a binary model file (layout in the module's docstring).

    Args:
        path: ``rigs.bin``, ``cameras.bin``, ``frames.bin``, ``images.bin`` or ``points3D.bin``.

    Raises:
        DamagedModelError: a count promises more than the file holds, a camera model is unknown,
            or bytes follow the last record.
    """
    path = Path(path)
    with _mapped(path) as data:
        records = _Records(data, path)
        _BINARY_WALKS[path.name](records)
        if records.offset != len(data):
            raise records.damaged(f"{len(data) - records.offset} bytes follow its last record")


def check_text_file(path: Path) -> None:
    """Check that a text model file ends with a line break and holds the records its header counts.

    Records are counted as COLMAP reads them: lines that are empty or start with ``#`` are
    skipped, except that the line after an image's is its 2-D points, whatever it holds.

    Args:
        path: ``rigs.txt``, ``cameras.txt``, ``frames.txt``, ``images.txt`` or ``points3D.txt``.

    Raises:
        DamagedModelError: the last line is cut off, or the records are fewer or more than the
            ``# Number of ...: N`` header line says.
    """
    path = Path(path)
    lines_per_record = _TEXT_LINES_PER_RECORD[path.name]
    declared, records, pending, last = None, 0, 0, b"\n"
    with path.open("rb") as file:
        for line in file:
            last, stripped = line, line.strip()
            if pending:
                pending -= 1
            elif stripped.startswith(b"#"):
                match = _TEXT_COUNT.match(stripped)
                declared = int(match[1]) if match else declared
            elif stripped:
                records, pending = records + 1, lines_per_record - 1
    if not last.endswith(b"\n") or pending:
        raise _damaged(path, "its last record is cut off")
    if declared is not None and records != declared:
        raise _damaged(path, f"its header says {declared} records, it holds {records}")


def check_model_files(folder: Path) -> None:
    """Check a COLMAP model folder's files before pycolmap reads them (see the module's docstring).

    Args:
        folder: the model folder, binary or text.

    Raises:
        FileNotFoundError: the folder has neither the binary nor the text files of a model.
        DamagedModelError: one of its files is truncated or damaged.
    """
    folder = Path(folder)
    for suffix, check, names in ((".bin", check_binary_file, _BINARY_WALKS),
                                 (".txt", check_text_file, _TEXT_LINES_PER_RECORD)):
        if all((folder / f"{part}{suffix}").is_file() for part in REQUIRED_PARTS):
            for name in names:
                if (folder / name).is_file():
                    check(folder / name)
            return
    raise FileNotFoundError(f"{folder} is not a COLMAP model (no cameras, images and points3D .bin or .txt files); "
                            "pass a model folder such as a reconstruction's sparse/0")
