"""Structure-from-motion with PMatch: images, pairs, track merging, COLMAP database, mapping, export."""
