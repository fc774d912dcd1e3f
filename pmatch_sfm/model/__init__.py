"""The PMatch network: configuration, components, inference API and checkpoints."""

from .config import PRESETS, PMatchConfig, get_preset
from .pmatch import PMatch, PMatchOutput
from .result import MatchResult, SparseMatches

__all__ = ["PRESETS", "MatchResult", "PMatch", "PMatchConfig", "PMatchOutput", "SparseMatches",
           "get_preset"]
