"""Training PMatch inside the package: dataset readers, losses, pMIM and finetuning.

The synthetic training pairs come from :mod:`pmatch_sfm.synthetic`.
"""
