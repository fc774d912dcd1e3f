"""One-off experiments behind measurements of the documents (README.md here)."""
