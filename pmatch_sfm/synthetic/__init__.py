"""Synthetic data with exact ground truth, for training, tests and benchmarks.

* :mod:`.rendering`: textured 3-D scenes (rooms, boxes, free planes, clutter) and the ray-cast
  renderer whose depth, surface ids and warps between views are exact;
* :mod:`.planar_scenes`: training pairs drawn from those scenes;
* :mod:`.homography_pairs`: training pairs from photos seen through random homographies;
* :mod:`.photometric`: the random photometric changes applied to the views of a pair;
* :mod:`.colmap_scenes`: SfM scenes written as images plus a ground-truth COLMAP model, with
  exact 3-D points, oracle matches and EXIF-tagged JPEGs.

It uses only the base modules, so that both :mod:`pmatch_sfm.training` and :mod:`pmatch_sfm.sfm`
may import it.
"""
