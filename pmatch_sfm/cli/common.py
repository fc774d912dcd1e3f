"""Option tables shared by several commands: the model, and PMatch's matching settings."""

from __future__ import annotations

from ..model.config import OFFICIAL_SETTINGS
from .options import ConfigOption


def model_options(section: str = "model") -> tuple[ConfigOption, ...]:
    """``--weights``, ``--official-settings`` and ``--device`` of the :class:`ModelSpec` at ``section``."""
    return (ConfigOption(f"{section}.weights", metavar="NAME|PATH"),
               ConfigOption(f"{section}.official_settings", choices=tuple(sorted(OFFICIAL_SETTINGS))),
               ConfigOption(f"{section}.device"))


PAIR_SET_FIELDS = ("max_load_side", "batch_size", "feature_cache_mb")
"""Matching settings that apply to a set of pairs (loading, batching, caching), not to one pair."""


def matching_options(section: str = "matching", pair_sets: bool = True) -> tuple[ConfigOption, ...]:
    """The options of the :class:`~pmatch_sfm.matching.dense.DenseMatchingConfig` at ``section``.

    ``pair_sets``: also those of :data:`PAIR_SET_FIELDS` (commands that match many pairs).
    """
    options = (ConfigOption(f"{section}.num_matches", aliases=("num",)),
               ConfigOption(f"{section}.threshold"),
               ConfigOption(f"{section}.max_cycle_error", metavar="PX|off"),
               ConfigOption(f"{section}.working_size", metavar="PX"),
               ConfigOption(f"{section}.upsample_size", metavar="PX"),
               ConfigOption(f"{section}.max_load_side", metavar="PX"),
               ConfigOption(f"{section}.batch_size"),
               ConfigOption(f"{section}.feature_cache_mb", metavar="MB"),
               ConfigOption(f"{section}.propagation", metavar="DISTANCES[:MARGIN[:MIN_CORRELATION[:FINALISTS]]]|off"),
               ConfigOption(f"{section}.subpixel", metavar="RADIUS[:SIGMA[:DISCARD_BELOW]]|off"),
               ConfigOption(f"{section}.selection", metavar="OVERSAMPLE[:BINS]|off"))
    return tuple(o for o in options if pair_sets or o.path.rsplit(".", 1)[-1] not in PAIR_SET_FIELDS)
