"""Dataset readers on tiny fixtures written in each dataset's layout from a rendered scene."""

import cv2
import h5py
import numpy as np
import pytest
import torch

from pmatch_sfm.coordinates import pixels_to_normalized
from pmatch_sfm.synthetic.rendering import Camera, correspondence, render, sample_cameras, sample_scene
from pmatch_sfm.training.datasets import (
    ColmapPairs,
    MegaDepthPairs,
    ScanNetPairs,
    read_colmap_array,
    warp_from_depth,
    write_colmap_array,
)
from tests.conftest import textured_image

SIZE = (48, 64)


def scene_and_cameras():
    photos = [cv2.GaussianBlur(textured_image(128, 128, seed=s), (0, 0), 2) for s in range(3)]
    rng = np.random.default_rng(2)
    scene = sample_scene(photos, rng, "boxes")
    return scene.surfaces, sample_cameras(rng, scene, SIZE, max_angle_deg=15)


@pytest.fixture(scope="module")
def rendered():
    rectangles, cameras = scene_and_cameras()
    views = [render(rectangles, c) for c in cameras]
    depth = [np.where(np.isfinite(v.depth), v.depth, 0.0).astype(np.float32) for v in views]
    poses = []
    for c in cameras:
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = c.R, c.t
        poses.append(pose)
    return views, depth, poses


def quaternion(R):
    """(w, x, y, z) of a rotation matrix (w > 0 branch suffices for the small test rotations)."""
    w = np.sqrt(max(1e-12, 1 + np.trace(R))) / 2
    return w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)


def expected_warp(views):
    pixels, valid = correspondence(views[0], views[1])
    return pixels_to_normalized(torch.from_numpy(pixels), SIZE).float(), torch.from_numpy(valid)


def check(sample, views):
    warp, valid = expected_warp(views)
    assert valid.float().mean() > 0.2
    both = valid & sample["valid0"]
    assert both.sum() > 0.8 * valid.sum() and (sample["valid0"] & ~valid).sum() < 0.05 * valid.sum()
    assert (sample["warp0to1"][both] - warp[both]).abs().max() < 1e-3
    assert sample["image0"].shape == (3, *SIZE)


def test_warp_from_depth_matches_the_renderer(rendered):
    views, depth, poses = rendered
    pixels, valid = warp_from_depth(depth[0], depth[1], views[0].camera.K, views[1].camera.K,
                                    poses[1] @ np.linalg.inv(poses[0]))
    truth, truth_valid = correspondence(views[0], views[1])
    assert np.mean(valid == truth_valid) > 0.97
    np.testing.assert_allclose(pixels[valid & truth_valid], truth[valid & truth_valid], atol=1e-3)


def test_megadepth_reader_loftr_and_dkm_layouts(rendered, tmp_path):
    views, depth, poses = rendered
    paths, depth_paths = [], []
    for i, view in enumerate(views):
        cv2.imwrite(str(tmp_path / f"{i}.png"), view.image[..., ::-1])
        with h5py.File(tmp_path / f"{i}.h5", "w") as f:
            f["depth"] = depth[i]
        paths.append(f"{i}.png")
        depth_paths.append(f"{i}.h5")
    intrinsics = np.stack([v.camera.K for v in views])
    pair_infos = np.empty(1, dtype=object)
    pair_infos[0] = ((0, 1), 0.4, None)
    np.savez(tmp_path / "scene.npz", image_paths=np.array(paths), depth_paths=np.array(depth_paths),
             intrinsics=intrinsics, poses=np.stack(poses), pair_infos=pair_infos)
    check(MegaDepthPairs(tmp_path, [tmp_path / "scene.npz"], SIZE)[0], views)
    np.save(tmp_path / "scene.npy", {"image_paths": paths, "depth_paths": depth_paths, "intrinsics": intrinsics,
                                     "poses": np.stack(poses), "pairs": [(0, 1)], "overlaps": [0.4]})
    check(MegaDepthPairs(tmp_path, [tmp_path / "scene.npy"], SIZE)[0], views)
    with pytest.raises(ValueError, match="no MegaDepth pairs"):
        MegaDepthPairs(tmp_path, [tmp_path / "scene.npy"], SIZE, overlap=(0.5, 0.7))


class WritesMarker:
    """Unpickles into a call of ``exec`` that creates ``marker``: what a malicious scene file does."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return exec, (f"open({self.marker!r}, 'w').close()",)


def test_megadepth_scene_info_that_names_code_is_refused_before_it_runs(tmp_path):
    from pmatch_sfm.training.datasets import megadepth_pose_pairs

    marker = tmp_path / "ran"
    pair_infos = np.empty(1, dtype=object)
    pair_infos[0] = ((0, 1), 0.4, WritesMarker(marker))
    np.savez(tmp_path / "scene.npz", image_paths=np.array(["a.jpg", "b.jpg"]), depth_paths=np.array(["a.h5", "b.h5"]),
             intrinsics=np.stack([np.eye(3)] * 2), poses=np.stack([np.eye(4)] * 2), pair_infos=pair_infos)
    np.save(tmp_path / "scene.npy", {"image_paths": ["a.jpg"], "pairs": [(0, 1)], "overlaps": [WritesMarker(marker)]})
    for info in ("scene.npz", "scene.npy"):
        with pytest.raises(ValueError, match=f"{info}.* refers to builtins.exec, which would run code"):
            MegaDepthPairs(tmp_path, [tmp_path / info], SIZE)
        with pytest.raises(ValueError, match="refers to builtins.exec"):
            megadepth_pose_pairs(tmp_path, [tmp_path / info])
    assert not marker.exists()


def test_megadepth_reader_scales_and_crops_consistently(rendered, tmp_path):
    views, depth, poses = rendered
    for i, view in enumerate(views):  # stored at twice the size: the reader must rescale K
        cv2.imwrite(str(tmp_path / f"{i}.png"), cv2.resize(view.image[..., ::-1], (128, 96)))
        with h5py.File(tmp_path / f"{i}.h5", "w") as f:
            f["depth"] = cv2.resize(depth[i], (128, 96), interpolation=cv2.INTER_NEAREST)
    intrinsics = np.stack([np.diag([2.0, 2.0, 1.0]) @ v.camera.K for v in views])
    np.save(tmp_path / "s.npy", {"image_paths": ["0.png", "1.png"], "depth_paths": ["0.h5", "1.h5"],
                                 "intrinsics": intrinsics, "poses": np.stack(poses), "pairs": [(0, 1)],
                                 "overlaps": [0.4]})
    check(MegaDepthPairs(tmp_path, [tmp_path / "s.npy"], SIZE)[0], views)


def test_scannet_reader(rendered, tmp_path):
    """ScanNet has one intrinsics matrix per scene: view 1 is re-rendered with view 0's."""
    views, depth, poses = rendered
    camera = views[1].camera
    views = [views[0], render(scene_and_cameras()[0], Camera(views[0].camera.K, camera.R, camera.t, SIZE))]
    depth = [depth[0], np.where(np.isfinite(views[1].depth), views[1].depth, 0.0).astype(np.float32)]
    folder = tmp_path / "scene0007_01"
    for sub in ("color", "depth", "pose"):
        (folder / sub).mkdir(parents=True)
    for i, (frame, view) in enumerate(zip((10, 20), views, strict=True)):
        cv2.imwrite(str(folder / "color" / f"{frame}.jpg"), view.image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 98])
        cv2.imwrite(str(folder / "depth" / f"{frame}.png"), np.round(depth[i] * 1000).astype(np.uint16))
        np.savetxt(folder / "pose" / f"{frame}.txt", np.linalg.inv(poses[i]))
    np.savez(tmp_path / "index.npz", name=np.array([[7, 1, 10, 20]]))
    np.savez(tmp_path / "intrinsics.npz", scene0007_01=views[0].camera.K)
    check(ScanNetPairs(tmp_path, tmp_path / "index.npz", tmp_path / "intrinsics.npz", SIZE)[0], views)


def test_colmap_reader_dense_and_sparse(rendered, tmp_path):
    views, depth, poses = rendered
    model, images, depths = tmp_path / "sparse", tmp_path / "images", tmp_path / "depth"
    for d in (model, images, depths):
        d.mkdir()
    cams, imgs = [], []
    points = []
    rng = np.random.default_rng(0)
    _, valid = correspondence(views[0], views[1])
    rows, cols = np.nonzero(valid)
    pick = rng.choice(len(rows), 40, replace=False)
    for i, view in enumerate(views):
        name = f"{i}.png"
        cv2.imwrite(str(images / name), view.image[..., ::-1])
        write_colmap_array(depths / f"{name}.geometric.bin", depth[i])
        K = view.camera.K
        cams.append(f"{i + 1} PINHOLE {SIZE[1]} {SIZE[0]} {K[0, 0]} {K[1, 1]} {K[0, 2]} {K[1, 2]}")
        qw, qx, qy, qz = quaternion(view.camera.R)
        obs = []
        for k in pick:
            world = views[0].points[rows[k], cols[k]]
            cam = view.camera.R @ world + view.camera.t
            px = (view.camera.K @ cam)[:2] / cam[2]
            obs.append(f"{px[0]} {px[1]} {k + 1}")
        imgs.append(f"{i + 1} {qw} {qx} {qy} {qz} {' '.join(map(str, view.camera.t))} {i + 1} {name}\n"
                    + " ".join(obs))
    for j, k in enumerate(pick):
        x = views[0].points[rows[k], cols[k]]
        points.append(f"{k + 1} {x[0]} {x[1]} {x[2]} 0 0 0 0.1 1 {j} 2 {j}")
    (model / "cameras.txt").write_text("\n".join(cams) + "\n")
    (model / "images.txt").write_text("\n".join(imgs) + "\n")
    (model / "points3D.txt").write_text("\n".join(points) + "\n")
    np.testing.assert_array_equal(read_colmap_array(depths / "0.png.geometric.bin"), depth[0])
    check(ColmapPairs(model, images, SIZE, depth_dir=depths, min_shared=10)[0], views)
    sparse = ColmapPairs(model, images, SIZE, min_shared=10)[0]
    warp, _ = expected_warp(views)
    assert 30 <= int(sparse["valid0"].sum()) <= 40
    assert torch.equal(sparse["known0"], sparse["valid0"])
    assert (sparse["warp0to1"][sparse["valid0"]] - warp[sparse["valid0"]]).abs().max() < 0.02
    # Every stride keeps supervision (a cell per observation), so coarse losses see it too.
    from pmatch_sfm.training.supervision import truths_from_sample

    truths = truths_from_sample({k: v[None] for k, v in sparse.items()}, "0", SIZE)
    assert all(truths[s].valid.sum() >= 10 for s in (8, 4, 2, 1))
    assert torch.equal(truths[8].known, truths[8].valid)
    with pytest.raises(ValueError, match="share 100"):
        ColmapPairs(model, images, SIZE, min_shared=100)


def test_depth_pairs_carry_plane_segments_and_truth_at_every_stride(rendered):
    """Depth data: plane ids from the co-planarity rule follow the renderer's planes, and the truth
    at each stride (from depth at the cells' centres) is the renderer's at those centres."""
    from pmatch_sfm.synthetic.rendering import downscaled
    from pmatch_sfm.training.datasets import View, pair_sample
    from pmatch_sfm.training.supervision import truths_from_sample

    views, depth, poses = rendered
    rectangles, _ = scene_and_cameras()
    pair = pair_sample(*(View(v.image, d, v.camera.K, np.eye(3), SIZE) for v, d in zip(views, depth, strict=True)),
                       poses[1] @ np.linalg.inv(poses[0]))
    batch = {k: v[None] for k, v in pair.items()}
    truths = truths_from_sample(batch, "0", SIZE)
    plane = pair["plane0"].numpy()
    assert (plane[pair["valid0"].numpy()] >= 0).mean() > 0.7
    for segment in range(plane.max() + 1):
        true_ids = views[0].surface[plane == segment]
        assert np.mean(true_ids == np.bincount(true_ids).argmax()) > 0.9
    pixel = torch.tensor([SIZE[1] / 2, SIZE[0] / 2])
    for stride in (2, 4, 8):
        truth = truths[stride]
        assert truth.warp.shape == (1, SIZE[0] // stride, SIZE[1] // stride, 2)
        assert truth.valid.float().mean() > 0.7 * truths[1].valid.float().mean()
        assert (truth.plane[truth.valid] >= 0).float().mean() > 0.7
        exact, exact_valid = correspondence(render(rectangles, downscaled(views[0].camera, stride)), views[1])
        exact = pixels_to_normalized(torch.from_numpy(exact), SIZE).float()
        both = truth.valid[0] & torch.from_numpy(exact_valid)
        assert both.sum() > 0.9 * truth.valid.sum()
        error = ((truth.warp[0] - exact)[both] * pixel).norm(dim=-1)
        assert error.median() < 0.01 and error.max() < 0.5
    # The homography loss sees those segments: a shift constant on each true plane costs (almost)
    # nothing, the same shift drawn per pixel costs a lot.
    from pmatch_sfm.training.losses import homography_loss

    truth = truths[1]
    per_plane = torch.from_numpy(views[0].surface).float()[None, ..., None] * torch.tensor([0.01, -0.02])
    per_pixel = per_plane.flatten(1, 2)[:, torch.randperm(per_plane[0, ..., 0].numel())].view_as(per_plane)
    losses = [homography_loss(truth.warp + shift, truth.warp, truth.valid, truth.plane, 600,
                              torch.Generator().manual_seed(0)) for shift in (per_plane, per_pixel)]
    assert losses[1] > 0 and losses[0] < 0.05 * losses[1]


def test_pair_list_and_dataset_specs(tmp_path):
    from pmatch_sfm.training.datasets import open_dataset

    for name in ("a.png", "b.png"):
        cv2.imwrite(str(tmp_path / name), textured_image(60, 90, seed=len(name)))
    (tmp_path / "pairs.txt").write_text("# comment\na.png b.png\n")
    pairs = open_dataset(f"pairs:{tmp_path / 'pairs.txt'}:{tmp_path}", SIZE)
    sample = pairs[0]
    assert sample["image0"].shape == (3, *SIZE) and not sample["valid0"].any() and not sample["known0"].any()
    (tmp_path / "bad.txt").write_text("a.png\n")
    with pytest.raises(ValueError, match="bad.txt:1"):
        open_dataset(f"pairs:{tmp_path / 'bad.txt'}:{tmp_path}", SIZE)
    with pytest.raises(ValueError, match="bad dataset spec"):
        open_dataset("imagenet:/data", SIZE)
    with pytest.raises(FileNotFoundError):
        open_dataset(f"scannet:{tmp_path}:{tmp_path / 'no.npz'}:{tmp_path / 'no2.npz'}", SIZE)


def test_pose_pairs_of_megadepth_and_scannet_layouts(tmp_path):
    from pmatch_sfm.training.datasets import megadepth_pose_pairs, scannet_pose_pairs

    def pose(angle, shift):
        c, s = np.cos(angle), np.sin(angle)
        m = np.eye(4)
        m[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        m[:3, 3] = shift
        return m
    world_to_cam = [pose(0.0, [0, 0, 0]), pose(0.3, [1.0, 0, 0.5])]
    k = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    info = tmp_path / "scene.npz"
    pair_infos = np.empty(1, dtype=object)
    pair_infos[0] = ((0, 1), 0.5, None)
    np.savez(info, image_paths=np.array(["a.jpg", "b.jpg"], dtype=object), intrinsics=np.stack([k, k]),
             poses=np.stack(world_to_cam), pair_infos=pair_infos)
    (image0, image1, k0, k1, rotation, translation), = megadepth_pose_pairs(tmp_path, [info])
    assert image0 == tmp_path / "a.jpg" and image1 == tmp_path / "b.jpg"
    expected = world_to_cam[1] @ np.linalg.inv(world_to_cam[0])
    np.testing.assert_allclose(rotation, expected[:3, :3])
    np.testing.assert_allclose(translation, expected[:3, 3])
    np.testing.assert_allclose(k0, k)
    # ScanNet stores camera-to-world poses: the same relative pose must come out.
    scene = tmp_path / "scans" / "scene0001_00" / "pose"
    scene.mkdir(parents=True)
    for frame, m in zip((10, 20), world_to_cam, strict=True):
        np.savetxt(scene / f"{frame}.txt", np.linalg.inv(m))
    np.savez(tmp_path / "test.npz", name=np.array([[1, 0, 10, 20]]))
    np.savez(tmp_path / "intrinsics.npz", scene0001_00=k)
    (_, _, _, _, rotation, translation), = scannet_pose_pairs(tmp_path / "scans", tmp_path / "test.npz",
                                                             tmp_path / "intrinsics.npz")
    np.testing.assert_allclose(rotation, expected[:3, :3], atol=1e-9)
    np.testing.assert_allclose(translation, expected[:3, 3], atol=1e-9)
