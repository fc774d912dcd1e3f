"""pmatch-sfm: the PMatch dense matcher for COLMAP structure-from-motion."""

from .model import MatchResult, PMatch, PMatchConfig, SparseMatches

__version__ = "0.1.0"
__all__ = ["MatchResult", "PMatch", "PMatchConfig", "SparseMatches", "__version__"]
