"""Training PMatch inside the package: data engine, losses, finetuning (pMIM to follow)."""
