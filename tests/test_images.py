"""Reading image files: sizes from headers, and the pixel limit checked before decoding."""

import cv2
import numpy as np
import pytest

from pmatch_sfm.images import ImageReadError, ImageTooLargeError, load_image, read_image_size
from pmatch_sfm.synthetic.colmap_scenes import with_exif
from tests.conftest import textured_image
from tests.crafted_images import claims_of_every_format, png_claiming

RGB = textured_image(37, 53, seed=0)
"""Odd sides, so that width and height cannot be swapped unnoticed."""


@pytest.mark.parametrize("name, image, options", [
    ("rgb.png", RGB, []), ("grey16.png", RGB[..., 0].astype(np.uint16) * 257, []), ("rgb.jpg", RGB, []),
    ("progressive.jpg", RGB, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]), ("grey.bmp", RGB[..., 0], []), ("rgb.bmp", RGB, []),
    ("rgb16.tif", RGB.astype(np.uint16) * 257, []), ("lossy.webp", RGB, [cv2.IMWRITE_WEBP_QUALITY, 80]),
    ("lossless.webp", RGB, [cv2.IMWRITE_WEBP_QUALITY, 101]), ("grey.pgm", RGB[..., 0], []),
    ("ascii.ppm", RGB, [cv2.IMWRITE_PXM_BINARY, 0]),
])
def test_header_sizes_are_the_decoded_sizes(tmp_path, name, image, options):
    path = tmp_path / name
    assert cv2.imwrite(str(path), image, options)
    assert read_image_size(path) == cv2.imread(str(path), cv2.IMREAD_UNCHANGED).shape[:2] == (37, 53)


def test_header_sizes_of_exif_jpegs_and_every_tiff_layout(tmp_path):
    jpeg = cv2.imencode(".jpg", RGB)[1].tobytes()
    (tmp_path / "exif.jpg").write_bytes(with_exif(jpeg, orientation=6))  # an APP1 segment before the frame
    assert read_image_size(tmp_path / "exif.jpg") == (37, 53)
    after_app0 = 4 + int.from_bytes(jpeg[4:6], "big")
    (tmp_path / "padded.jpg").write_bytes(jpeg[:after_app0] + bytes(10) + jpeg[after_app0:])  # libjpeg skips them
    assert read_image_size(tmp_path / "padded.jpg") == cv2.imread(str(tmp_path / "padded.jpg")).shape[:2]
    tifffile = pytest.importorskip("tifffile")
    for options in ({"byteorder": ">"}, {"bigtiff": True}, {"bigtiff": True, "byteorder": ">"}):
        tifffile.imwrite(tmp_path / "layout.tif", RGB, **options)
        assert read_image_size(tmp_path / "layout.tif") == (37, 53), options


def test_files_without_a_known_header_have_no_size(tmp_path):
    for data in (b"", b"GIF89a" + b"\0" * 40, b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff\xe0\x00"):
        (tmp_path / "file").write_bytes(data)
        assert read_image_size(tmp_path / "file") is None


@pytest.mark.parametrize("name", sorted(claims_of_every_format(1, 1)))
def test_huge_header_claims_are_refused_without_decoding(tmp_path, monkeypatch, name):
    path = tmp_path / name
    path.write_bytes(claims_of_every_format(60000, 50000)[name])
    assert read_image_size(path) == (50000, 60000)
    monkeypatch.setattr(cv2, "imdecode", lambda *args: pytest.fail("decoded an image over the limit"))
    with pytest.raises(ImageTooLargeError, match=f"{name}: 60000x50000 pixels is over the limit of 50 MP"):
        load_image(path)


def test_a_lowered_limit_refuses_a_real_image_and_no_limit_reads_it(tmp_path):
    path = tmp_path / "photo.png"
    cv2.imwrite(str(path), RGB)
    with pytest.raises(ImageTooLargeError, match="53x37 pixels is over the limit of 0.001 MP"):
        load_image(path, max_pixels=1000)
    assert load_image(path, max_pixels=None).shape == (37, 53, 3)


def test_opencv_exceptions_become_errors_that_name_the_file(tmp_path):
    path = tmp_path / "huge.png"
    path.write_bytes(png_claiming(50000, 50000))  # over OpenCV's own limit, which raises before allocating
    with pytest.raises(ImageReadError, match=r"huge.png: could not decode it as an image \(OpenCV: "):
        load_image(path, max_pixels=None)


def test_a_file_without_a_known_header_is_decoded_only_when_small(tmp_path):
    path = tmp_path / "odd.jpg"
    path.write_bytes(b"GIF89a" + b"\0" * 2000)
    with pytest.raises(ImageReadError, match="header gives no image size .* too large to decode blindly"):
        load_image(path, max_pixels=1000_000)  # at most 1,000 bytes may be decoded blindly
    with pytest.raises(ImageReadError, match="could not decode it as an image"):
        load_image(path, max_pixels=None)
