"""Scripts of the repository, run from its root: ``python -m scripts.<folder>.<name>`` (see each folder's README)."""
