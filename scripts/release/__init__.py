"""Release tooling: shipping weights, the GPU training script, fixtures and the documents' tables (README.md here)."""
