"""Training only part of a model: every submodule outside the named ones stays as it is.

A name is a dotted prefix of parameter names: ``"refiners"`` trains all four refiners,
``"refiners.2"`` only the stride-2 one. Frozen parameters get no gradient, so the backward pass
stops where the trained part begins (finetuning the refiners alone skips the encoder's and the
transformers' backward), and frozen submodules run in eval mode, so their BatchNorm layers keep
their statistics and normalise with them. The trained part's BatchNorm statistics can be kept
too: a short finetune on data whose image statistics differ (stronger photometric changes, say)
otherwise moves the running statistics before the weights have learned anything.
"""

from __future__ import annotations

from collections.abc import Sequence

from torch import nn


def _within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def check_trainable(model: nn.Module, trainable: Sequence[str]) -> None:
    """Raise ``ValueError`` unless every name of ``trainable`` is a prefix of some parameter's name."""
    names = [name for name, _ in model.named_parameters()]
    unknown = [prefix for prefix in trainable if not any(_within(name, prefix) for name in names)]
    if unknown:
        top_level = sorted({name.split(".")[0] for name in names})
        raise ValueError(f"trainable names {unknown} match no parameter of the model; use submodule names "
                         f"such as {top_level} or a dotted part of one (e.g. 'refiners.2')")


def freeze_all_but(model: nn.Module, trainable: Sequence[str], batchnorm_statistics: bool = True) -> None:
    """Train only the submodules named in ``trainable`` (all of the model if it is empty).

    Sets ``requires_grad`` of every parameter, then puts the frozen parts in eval mode
    (:func:`frozen_parts_to_eval`).
    """
    if trainable:
        check_trainable(model, trainable)
        for name, parameter in model.named_parameters():
            parameter.requires_grad_(any(_within(name, prefix) for prefix in trainable))
    frozen_parts_to_eval(model, batchnorm_statistics)


def frozen_parts_to_eval(model: nn.Module, batchnorm_statistics: bool = True) -> None:
    """Eval mode for each submodule whose parameters are all frozen (``requires_grad`` false).

    With ``batchnorm_statistics`` false, every BatchNorm layer is in eval mode too: the trained
    ones keep their running statistics and normalise with them, so only their weights learn.
    Call it after every ``model.train()``, which puts every submodule back in training mode.
    """
    for module in model.modules():
        parameters = list(module.parameters())
        if parameters and not any(p.requires_grad for p in parameters):
            module.eval()
        elif not batchnorm_statistics and isinstance(module, nn.modules.batchnorm._BatchNorm):
            module.eval()
