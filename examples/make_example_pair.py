"""Regenerate the bundled example pair (needs scikit-image; the outputs are committed).

Image 0 is scikit-image's ``coffee`` photo (public domain, CC0); image 1 is the same photo seen
through a known perspective homography with a brightness/contrast change. ``H_0to1.txt`` maps
image-0 pixels to image-1 pixels, both in COLMAP's convention (top-left pixel centre at
(0.5, 0.5)). The coffee photo is excluded from every training set of this project.

    python examples/make_example_pair.py
"""

from pathlib import Path

import cv2
import numpy as np
from skimage import data

HERE = Path(__file__).resolve().parent / "pair"


def main() -> None:
    image0 = data.coffee()  # (400, 600, 3) RGB
    h, w = image0.shape[:2]
    corners = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    moved = np.float32([[40, 25], [w - 15, 50], [w - 60, h - 20], [10, h - 45]])
    homography = cv2.getPerspectiveTransform(corners, moved)  # edge-based pixel coordinates
    # OpenCV's warp samples integer pixel centres: conjugate by the half-pixel shift.
    shift = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1]])
    opencv_h = np.linalg.inv(shift) @ homography @ shift
    image1 = cv2.warpPerspective(image0, opencv_h, (w, h), flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_CONSTANT)
    image1 = np.clip(image1.astype(np.float32) * 0.8 + 20, 0, 255).astype(np.uint8)
    HERE.mkdir(exist_ok=True)
    cv2.imwrite(str(HERE / "coffee_0.jpg"), image0[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 92])
    cv2.imwrite(str(HERE / "coffee_1.jpg"), image1[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 92])
    np.savetxt(HERE / "H_0to1.txt", homography / homography[2, 2], fmt="%.10f")


if __name__ == "__main__":
    main()
