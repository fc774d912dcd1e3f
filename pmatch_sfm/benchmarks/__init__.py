"""Benchmarks users can run: PMatch against the matchers they would pick instead, on the same data.

``pmatch-sfm benchmark`` runs them (``python -m pipelines.benchmark`` is the same command):

* :mod:`.config`: :class:`~.config.BenchmarkConfig`, what a run compares and on which suites;
* :mod:`.method_names`, :mod:`.methods`, :mod:`.peers`: the methods by name, behind one interface
  (PMatch with any weights or checkpoint, COLMAP SIFT, kornia's learned sparse matchers);
* :mod:`.data`: the data the suites read, and what to install where some is missing (nothing is
  ever downloaded);
* the suites: :mod:`.real` (real pairs with ground truth), :mod:`.homography` (HPatches-like
  pairs), :mod:`.pose` (rendered pose pairs, and MegaDepth / ScanNet when given),
  :mod:`.sfm_suite` (scenes through the reconstruction) and :mod:`.speed`;
* :mod:`.report`: the tables and the report files; :mod:`.run`: a whole run.

It sits above :mod:`pmatch_sfm.sfm` and below :mod:`pmatch_sfm.cli`.
"""
