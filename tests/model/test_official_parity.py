"""The ``official`` preset reproduces the authors' code stage by stage (data: ``tests/data/official_parity``).

One ``match()`` call of the official layout at the authors' ScanNet settings (480x640, symmetric)
runs on the stored input with the synthetic weights of the data's README; forward hooks record
every stage, and each test compares one stage with the authors' outputs.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch

from pmatch_sfm import PMatch
from pmatch_sfm.images import load_image, resize
from pmatch_sfm.model.config import get_preset, with_official_settings

DATA = Path(__file__).resolve().parents[1] / "data" / "official_parity"
EXAMPLE_PAIR = Path(__file__).resolve().parents[2] / "examples" / "pair"
HEIGHT, WIDTH = 480, 640
COARSE_GRID = (HEIGHT // 8, WIDTH // 8)
SUBSAMPLED = {2: 2, 1: 4}  # stride -> pixel step of the stored maps
WARP_TOLERANCE_PX = 0.01
LOGIT_TOLERANCE = 0.02
MATCH_CERTAINTY_TOLERANCE = 0.005
FEATURE_TOLERANCE = 1e-4  # relative to the largest magnitude of the stored probe


def synthetic_tensor(name: str, shape: tuple[int, ...], gains: list[tuple[re.Pattern[str], float]]) -> torch.Tensor:
    """The tensor ``name`` of the data's weight recipe."""
    generator = torch.Generator().manual_seed(zlib.crc32(name.encode("utf-8")))
    leaf = name.rsplit(".", 1)[-1]
    if leaf == "num_batches_tracked":
        return torch.zeros(shape, dtype=torch.int64)
    if leaf == "running_mean":
        return 0.1 * torch.randn(shape, generator=generator)
    if leaf == "running_var":
        return 0.5 + torch.rand(shape, generator=generator)
    if leaf == "bias":
        return 0.02 * torch.randn(shape, generator=generator)
    if len(shape) == 1:
        return 1 + 0.1 * torch.randn(shape, generator=generator)
    gain = next(value for pattern, value in gains if pattern.match(name))
    return torch.randn(shape, generator=generator) * float(np.float32(gain / math.sqrt(math.prod(shape[1:]))))


def check_against_checksums(name: str, tensor: torch.Tensor, expected: dict) -> bool:
    """True if bit-identical; otherwise the float64 sums must agree (another CPU's random stream)."""
    if hashlib.sha256(tensor.numpy().tobytes()).hexdigest() == expected["sha256"]:
        return True
    values = tensor.double()
    for key, value in (("sum", values.sum()), ("sumsq", values.square().sum())):
        assert math.isclose(float(value), expected[key], rel_tol=1e-5, abs_tol=1e-5), (
            f"{name}: {key} {float(value)} differs from the recipe's {expected[key]}")
    return False


@pytest.fixture(scope="module")
def weights() -> dict:
    return json.loads((DATA / "weights.json").read_text())


@pytest.fixture(scope="module")
def official_state(weights) -> dict[str, torch.Tensor]:
    gains = [(re.compile(pattern), gain) for pattern, gain in weights["gains"]]
    return {name: synthetic_tensor(name, tuple(info["shape"]), gains) for name, info in weights["tensors"].items()}


@pytest.fixture(scope="module")
def reference() -> dict[str, np.ndarray]:
    with np.load(DATA / "reference.npz") as data:
        return dict(data)


@pytest.fixture(scope="module")
def image_u8() -> np.ndarray:
    with np.load(DATA / "inputs.npz") as data:
        return data["image_u8"]


@pytest.fixture(scope="module")
def stages(official_state, image_u8) -> dict:
    """Every recorded stage of one ``match()`` call on the stored 480x640 input."""
    model = PMatch(with_official_settings(get_preset("official"), "scannet"))
    model.load_official_state_dict(official_state, "synthetic weights")
    recorded: dict[str, tuple] = {}

    def record(name: str):
        def hook(module, args, output):
            recorded[name] = (args, output)
        return hook

    modules = {"encoder": model.encoder, "T": model.pmim_transformer, "L": model.matching_transformer,
               "decoder": model.global_matcher.decoder, "network": model,
               "refiner8": model.refiners["8"], "refiner4": model.refiners["4"]}
    handles = [module.register_forward_hook(record(name)) for name, module in modules.items()]
    try:
        result = model.match(image_u8[0], image_u8[1])
    finally:
        for handle in handles:
            handle.remove()
    recorded["result"] = result
    return recorded


def tokens_to_map(tokens: torch.Tensor) -> np.ndarray:
    """Stride-8 tokens ``(B, N, C)`` as a map ``(B, C, 60, 80)``."""
    return tokens.transpose(1, 2).reshape(tokens.shape[0], -1, *COARSE_GRID).numpy()


def assert_features_match(ours: np.ndarray, reference: dict[str, np.ndarray], name: str) -> None:
    """Probe positions to ``FEATURE_TOLERANCE`` of the largest magnitude; channel sums over all positions."""
    h, w = ours.shape[-2:]
    rows, cols = reference[f"probe_rows_{h}x{w}"], reference[f"probe_cols_{h}x{w}"]
    probe, expected = ours[:, :, rows][:, :, :, cols], reference[f"{name}_probe"]
    error = np.abs(probe - expected).max() / np.abs(expected).max()
    assert error < FEATURE_TOLERANCE, f"{name}: relative error {error:.3g}"
    sums = ours.astype(np.float64).sum(axis=(2, 3))
    np.testing.assert_allclose(sums, reference[f"{name}_chan_sum"], rtol=1e-4, atol=1e-2 * np.sqrt(h * w),
                               err_msg=f"{name}: channel sums")
    np.testing.assert_allclose(np.square(ours.astype(np.float64)).sum(axis=(2, 3)),
                               reference[f"{name}_chan_sumsq"], rtol=1e-4, err_msg=f"{name}: channel sums of squares")


def end_point_errors(warp: np.ndarray, expected: np.ndarray) -> np.ndarray:
    """Pixel distances at 480x640 between normalised warps ``(B, 2, h, w)``."""
    half = np.array([WIDTH / 2, HEIGHT / 2]).reshape(1, 2, 1, 1)
    return np.sqrt(np.square((warp - expected) * half).sum(axis=1))


def test_synthetic_weights_follow_the_recipe(official_state, weights):
    assert len(official_state) == weights["total"]["num_tensors"] == 559
    bit_identical = [check_against_checksums(name, official_state[name], info)
                     for name, info in weights["tensors"].items()]
    assert sum(t.numel() for t in official_state.values()) == weights["total"]["num_elements"]
    if not all(bit_identical):
        pytest.skip(f"{bit_identical.count(False)} tensors agree by their sums only (another CPU's random stream)")


def test_pil_bicubic_resize_reproduces_the_authors_input(image_u8):
    for index, name in enumerate(("coffee_0.jpg", "coffee_1.jpg")):
        image = torch.from_numpy(load_image(EXAMPLE_PAIR / name)).permute(2, 0, 1)[None].float() / 255
        ours = (resize(image, (HEIGHT, WIDTH), "pil_bicubic")[0].permute(1, 2, 0) * 255).round().numpy()
        difference = np.abs(ours - image_u8[index].astype(np.float32))
        assert difference.max() <= 1 and (difference > 0).mean() < 0.005, name
        bilinear = (resize(image, (HEIGHT, WIDTH))[0].permute(1, 2, 0) * 255).round().numpy()
        assert np.abs(bilinear - image_u8[index]).max() > 1  # the check tells the filters apart


def test_network_input_is_the_normalised_image(stages, image_u8):
    (normalised,), _ = stages["encoder"]
    mean, std = np.array([0.485, 0.456, 0.406], np.float32), np.array([0.229, 0.224, 0.225], np.float32)
    expected = ((image_u8.astype(np.float32) / 255 - mean) / std).transpose(0, 3, 1, 2)
    np.testing.assert_allclose(normalised.numpy(), expected, atol=1e-6)


def test_encoder_matches_at_strides_8_4_2(stages, reference):
    _, pyramid = stages["encoder"]
    for scale in (8, 4, 2):
        assert_features_match(pyramid[scale].numpy(), reference, f"encoder_s{scale}")


def test_transformers_match_for_both_directions(stages, reference):
    (t_in, _), (t_out, _) = stages["T"]
    assert_features_match(tokens_to_map(t_in), reference, "transformer_T_in")
    assert_features_match(tokens_to_map(t_out), reference, "transformer_T_out")
    _, (query, support) = stages["L"]
    assert_features_match(tokens_to_map(query), reference, "transformer_L_out_query")
    assert_features_match(tokens_to_map(support), reference, "transformer_L_out_support")


def test_similarity_logits_match_for_both_directions(stages, reference):
    _, output = stages["network"]
    similarities = torch.cat([output.similarity, output.reverse_similarity]).double()
    rows = similarities[:, torch.from_numpy(reference["sim_row_index"])].numpy()
    assert np.abs(rows - reference["sim_rows"]).max() < LOGIT_TOLERANCE
    for name, ours in (("sim_row_max", similarities.amax(2)), ("sim_row_logsumexp", similarities.logsumexp(2)),
                       ("sim_col_logsumexp", similarities.logsumexp(1))):
        assert np.abs(ours.numpy() - reference[name]).max() < LOGIT_TOLERANCE, name
    assert (similarities.argmax(2).numpy() == reference["sim_row_argmax"]).mean() > 0.999
    np.testing.assert_allclose(similarities.sum((1, 2)).numpy(), reference["sim_sum"], rtol=1e-4)
    np.testing.assert_allclose(similarities.square().sum((1, 2)).numpy(), reference["sim_sumsq"], rtol=1e-4)


def test_coarse_embedding_and_decoder_match(stages, reference):
    (_, embedding), (certainty, warp) = stages["decoder"]
    assert_features_match(embedding.numpy(), reference, "gp_embedding")
    assert end_point_errors(warp.numpy(), reference["coarse_warp"]).max() < WARP_TOLERANCE_PX
    assert np.abs(certainty.numpy() - reference["coarse_certainty_logit"]).max() < LOGIT_TOLERANCE


def test_refiner_outputs_match_at_strides_8_and_4(stages, reference):
    for scale in (8, 4):
        _, (delta, displacement) = stages[f"refiner{scale}"]
        # Raw displacements are in units of s / 4 pixels of the working size (the update rule).
        pixels = np.abs(displacement.numpy() - reference[f"refiner_s{scale}_displacement"]).max() * scale / 4
        assert pixels < WARP_TOLERANCE_PX, f"stride {scale}: {pixels:.3g} px"
        assert np.abs(delta.numpy() - reference[f"refiner_s{scale}_certainty_delta"]).max() < LOGIT_TOLERANCE


def test_warps_and_certainty_logits_match_at_every_stride(stages, reference):
    _, output = stages["network"]
    for scale in (8, 4, 2, 1):
        step = SUBSAMPLED.get(scale, 1)
        warp = torch.cat([output.forward.warps[scale], output.backward.warps[scale]])[..., ::step, ::step]
        logits = torch.cat([output.forward.certainty_logits[scale],
                            output.backward.certainty_logits[scale]])[..., ::step, ::step]
        errors = end_point_errors(warp.numpy(), reference[f"warp_s{scale}"])
        assert errors.max() < WARP_TOLERANCE_PX, f"stride {scale}: max {errors.max():.3g} px"
        difference = np.abs(logits.numpy() - reference[f"certainty_logit_s{scale}"]).max()
        assert difference < LOGIT_TOLERANCE, f"stride {scale}: logits {difference:.3g}"


def test_match_returns_the_authors_certainty_and_clamped_warp(stages, reference):
    result, (_, output) = stages["result"], stages["network"]
    step = SUBSAMPLED[1]
    certainty = torch.cat([result.certainty0to1[0], result.certainty1to0[0]], dim=1)[::step, ::step]
    expected = reference["match_certainty"].astype(np.float32)
    assert np.abs(certainty.numpy() - expected).max() < MATCH_CERTAINTY_TOLERANCE
    raw = output.forward.warps[1].permute(0, 2, 3, 1)
    torch.testing.assert_close(result.warp0to1, raw.clamp(-1, 1))
    assert result.size0 == result.size1 == (HEIGHT, WIDTH)
