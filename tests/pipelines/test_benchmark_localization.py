"""The localization benchmark's alignment and summary (the runs themselves are benchmarks)."""

import numpy as np

from pipelines.benchmark_localization import similarity, summarise


def test_the_similarity_of_camera_centres_is_recovered():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(6, 3))
    angle = 0.7
    rotation = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    scale, found, shift = similarity(points, 2.5 * points @ rotation.T + [1.0, -2.0, 0.5])
    assert np.isclose(scale, 2.5) and np.allclose(found, rotation) and np.allclose(shift, [1.0, -2.0, 0.5])


def test_missing_queries_count_as_failures_in_every_recall():
    errors = {"a": (0.5, 0.004), "b": (3.0, 0.2)}  # degrees, centre error in scene units
    row = summarise(errors, ["a", "b", "c"], extent=2.0, unrelated_posed=1, unrelated=2)
    assert row["localized"] == "2/3" and row["unrelated_posed"] == "1/2"
    assert row["median_rotation_deg"] == 3.0 and row["median_centre_%_extent"] == 10.0
    assert row["recall_1%_1deg"] == row["recall_5%_2deg"] == 33.3 and row["recall_10%_5deg"] == 66.7
