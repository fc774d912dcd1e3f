"""Growing trained weights into a wider refiner layout without changing what they compute.

Adding a local correlation window to a refiner (``RefinerConfig.corr_radius``) appends
``(2r+1)^2`` channels to its input, and with them ``hidden_multiplier`` times as many
depth-wise channels to its blocks (their width is that multiple of the input's).
:func:`widen` copies every trained tensor into the leading block of its wider counterpart and
leaves the new channels at their fresh initialisation, except for the 1x1 convolutions: their
weights that read a new channel are set to zero. The new channels therefore reach no old
output, and the widened model computes exactly the function of the trained one (in eval mode)
while training can still move them: the new depth-wise filters and BatchNorms see their inputs,
and the zeroed 1x1 weights get gradients through them.
"""

from __future__ import annotations

import dataclasses

import torch

from .config import PMatchConfig
from .pmatch import PMatch


def _architecture(config: PMatchConfig) -> PMatchConfig:
    """``config`` without its inference defaults (working size, upsample pass)."""
    return dataclasses.replace(config, working_size=PMatchConfig.working_size, upsample_size=None)


def check_widening(source: PMatchConfig, target: PMatchConfig) -> None:
    """Raise ``ValueError`` unless ``target`` can hold ``source``'s weights unchanged.

    ``target`` may differ from ``source`` only by refiners with a correlation window where
    ``source`` has none or a smaller one.
    """
    same_elsewhere = dataclasses.replace(_architecture(target), refiners=source.refiners)
    if same_elsewhere != _architecture(source):
        raise ValueError("widening only adds correlation windows to refiners; the encoder, transformer "
                         "and global matcher of the two layouts must be the same")
    for old, new in zip(source.refiners, target.refiners, strict=True):
        if dataclasses.replace(new, corr_radius=old.corr_radius) != old or new.corr_radius < old.corr_radius:
            raise ValueError(f"the stride-{old.scale} refiner can only gain a correlation window "
                             f"(radius {old.corr_radius} -> {new.corr_radius}, other fields equal)")
        if old.corr_radius not in (0, new.corr_radius):
            raise ValueError(f"the stride-{old.scale} refiner's correlation window would change size "
                             f"({old.corr_radius} -> {new.corr_radius}): its channels would not line up")


def widen(model: PMatch, config: PMatchConfig, seed: int = 0) -> PMatch:
    """A model of layout ``config`` that computes what ``model`` computes.

    Args:
        model: trained weights.
        config: ``model.config`` with correlation windows added to some refiners (see
            :func:`check_widening`); its inference defaults are taken from ``model``.
        seed: seed of the fresh initialisation of the new channels.

    Returns:
        The widened model, in eval mode, with ``model``'s metadata plus ``"widened_from"``.
    """
    check_widening(model.config, config)
    config = dataclasses.replace(config, working_size=model.config.working_size,
                                 upsample_size=model.config.upsample_size)
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        wide = PMatch(config)
    trained = model.state_dict()
    state = wide.state_dict()
    for name, tensor in state.items():
        old = trained[name]
        if old.shape == tensor.shape:
            state[name] = old.clone()
            continue
        if old.dim() != tensor.dim() or any(o > n for o, n in zip(old.shape, tensor.shape, strict=True)):
            raise ValueError(f"{name}: cannot grow {tuple(old.shape)} into {tuple(tensor.shape)}")
        grown = tensor.clone()
        if grown.dim() == 4 and grown.shape[1] > old.shape[1] and grown.shape[2:] == (1, 1):
            grown[:, old.shape[1]:] = 0  # a 1x1 conv: new input channels reach no output
        grown[tuple(slice(0, s) for s in old.shape)] = old
        state[name] = grown
    wide.load_state_dict(state)
    wide.metadata = {**model.metadata, "widened_from": [dataclasses.asdict(r) for r in model.config.refiners]}
    return wide.eval()
