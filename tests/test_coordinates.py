import torch
import torch.nn.functional as F

from pmatch_sfm.coordinates import inside_image, normalized_grid, normalized_to_pixels, pixels_to_normalized


def test_grid_matches_grid_sample_pixel_centres():
    """Sampling an image at its own normalised grid returns the image (align_corners=False)."""
    image = torch.rand(1, 3, 5, 7)
    grid = normalized_grid(5, 7)[None]
    torch.testing.assert_close(F.grid_sample(image, grid, align_corners=False), image)


def test_pixel_conversion_uses_colmap_convention_and_round_trips():
    grid = normalized_grid(4, 6)
    pixels = normalized_to_pixels(grid, (4, 6))
    torch.testing.assert_close(pixels[0, 0], torch.tensor([0.5, 0.5]))
    torch.testing.assert_close(pixels[-1, -1], torch.tensor([5.5, 3.5]))
    torch.testing.assert_close(pixels_to_normalized(pixels, (4, 6)), grid)


def test_inside_image():
    points = torch.tensor([[0.0, 0.0], [1.0, -1.0], [1.01, 0.0], [0.0, -1.5]])
    assert inside_image(points).tolist() == [True, True, False, False]
