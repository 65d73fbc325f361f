"""KeypointNet-SAT forward pass: shapes, stages, decoding, gradients, teacher forcing."""

import numpy as np
import pytest
import torch
from model_helpers import random_keypoints, small_config

from dkpmv.models import KeypointNetConfig, KeypointNetSAT, keypoint_loss
from dkpmv.models.codes_torch import (
    bits_to_indices,
    cell_centres,
    decode_codes,
    expected_locations,
)
from dkpmv.models.keypoint_net import bit_confidence


def _model(cfg: KeypointNetConfig, seed: int = 0) -> KeypointNetSAT:
    torch.manual_seed(seed)
    return KeypointNetSAT(cfg, random_keypoints(cfg.num_keypoints, seed))


@pytest.mark.parametrize(
    "levels,initial_bits,crop", [(4, 2, 64), (4, 4, 64), (5, 2, 128), (6, 3, 64)]
)
def test_output_shapes_all_stages(gnn, levels, initial_bits, crop):
    cfg = small_config(gnn=gnn, levels=levels, initial_bits=initial_bits, crop_size=crop,
                       mask_head=True)
    model = _model(cfg).eval()
    b, n = 3, cfg.num_keypoints
    with torch.no_grad():
        out = model(torch.randn(b, 3, crop, crop))
    assert out.roi_logits.shape == (b, n)
    assert out.bit_logits.shape == (b, n, 2, levels)
    assert out.keypoints_crop.shape == (b, n, 2)
    assert out.confidence.shape == (b, n)
    assert out.mask_logits.shape == (b, 2, crop // 4, crop // 4)
    assert out.bits.shape == (b, n, 2, levels)
    assert len(out.sample_points) == levels - initial_bits == len(model.refine)
    # Hard bits threshold the logits; keypoints decode them to cell centres.
    torch.testing.assert_close(out.bits, (out.bit_logits > 0).float())
    torch.testing.assert_close(out.keypoints_crop, decode_codes(out.bits, crop))
    cell = crop / 2**levels
    assert torch.all(out.keypoints_crop >= cell / 2 - 0.5)
    assert torch.all(out.keypoints_crop <= crop - cell / 2 - 0.5)
    # Stage s samples at the centre of the own-bit cell on the 2^(b+s) grid.
    for s, uv in enumerate(out.sample_points):
        level = initial_bits + s
        torch.testing.assert_close(
            uv, cell_centres(bits_to_indices(out.bits[..., :level]), level, crop)
        )
    assert torch.all((out.confidence >= 0) & (out.confidence <= 1))
    torch.testing.assert_close(out.confidence, bit_confidence(out.roi_logits, out.bit_logits))


def test_expectation_decoding_reads_the_same_bits():
    """``decoding`` changes only how the bits become locations: the logits, the hard bits
    and the refinement samples are those of the hard decoding."""
    cfg = small_config(levels=5, initial_bits=2, crop_size=64)
    assert cfg.decoding == "hard"  # the default
    x = torch.randn(3, 3, 64, 64, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        hard = _model(cfg).eval()(x)
        soft = _model(small_config(levels=5, initial_bits=2, crop_size=64,
                                   decoding="expectation")).eval()(x)
    torch.testing.assert_close(soft.bit_logits, hard.bit_logits)
    torch.testing.assert_close(soft.bits, hard.bits)
    for a, b in zip(soft.sample_points, hard.sample_points):
        torch.testing.assert_close(a, b)
    torch.testing.assert_close(soft.keypoints_crop, expected_locations(soft.bit_logits, 64))
    torch.testing.assert_close(hard.keypoints_crop, decode_codes(hard.bits, 64))
    assert not torch.allclose(soft.keypoints_crop, hard.keypoints_crop)


def test_confidence_formula():
    roi = torch.tensor([[0.0, 10.0]])
    bits = torch.tensor([[[[0.0, 0.0], [0.0, 0.0]], [[20.0, -20.0], [20.0, 20.0]]]])
    conf = bit_confidence(roi, bits)
    # p = 0.5 everywhere -> 0.5 * 0.5; |logit| = 20 -> ~sigmoid(10)
    torch.testing.assert_close(conf, torch.tensor([[0.25, torch.sigmoid(torch.tensor(10.0))]]),
                               atol=1e-6, rtol=1e-6)


def test_refinement_strides_follow_cell_size():
    model = _model(small_config(crop_size=128, levels=5, initial_bits=2))
    # next-cell sizes 16, 8, 4 px -> decoder maps at strides 16, 8, 4
    assert [st.stride for st in model.refine] == [16, 8, 4]
    assert [st.level for st in model.refine] == [2, 3, 4]


def test_gradients_reach_every_parameter(gnn):
    cfg = small_config(gnn=gnn, mask_head=True, teacher_forcing=False)
    model = _model(cfg).train()
    # Zero-initialised layers (residual BN scales, the attention MLP output) block the
    # gradient of what precedes them at step 0; give them values as after training.
    with torch.no_grad():
        for p in model.parameters():
            if torch.all(p == 0):
                p.normal_(0, 0.1)
    b, n, s = 4, cfg.num_keypoints, cfg.crop_size
    g = torch.Generator().manual_seed(0)
    batch = {
        "roi": (torch.rand(b, n, generator=g) > 0.3).float(),
        "codes": torch.randint(0, 2, (b, n, 2, cfg.levels), generator=g).float(),
        "mask_visible": (torch.rand(b, s // 4, s // 4, generator=g) > 0.5).float(),
        "mask_full": (torch.rand(b, s // 4, s // 4, generator=g) > 0.5).float(),
    }
    out = model(torch.randn(b, 3, s, s, generator=g))
    keypoint_loss(out, batch).total.backward()
    missing = [name for name, p in model.named_parameters()
               if p.grad is None or not torch.any(p.grad != 0)]
    assert missing == []


def test_teacher_forcing_switch_changes_refinement_input():
    cfg = small_config(teacher_forcing=True)
    model = _model(cfg).train()
    b = 2
    x = torch.randn(b, 3, cfg.crop_size, cfg.crop_size)
    # Teacher codes chosen to disagree with the untrained network's own bits.
    with torch.no_grad():
        own = model(x)
    teacher = 1.0 - own.bits
    with torch.no_grad():
        forced = model(x, teacher)
        for s, uv in enumerate(forced.sample_points):
            level = cfg.initial_bits + s
            torch.testing.assert_close(
                uv, cell_centres(bits_to_indices(teacher[..., :level]), level, cfg.crop_size)
            )
            assert not torch.allclose(uv, own.sample_points[s])
        # The initial stage does not see the teacher; the refinement stages do.
        torch.testing.assert_close(forced.bit_logits[..., :cfg.initial_bits],
                                   own.bit_logits[..., :cfg.initial_bits])
        assert not torch.allclose(forced.bit_logits[..., cfg.initial_bits:],
                                  own.bit_logits[..., cfg.initial_bits:])
        # Switch off: the teacher codes are ignored.
        model.config.teacher_forcing = False
        free = model(x, teacher)
        torch.testing.assert_close(free.bit_logits, own.bit_logits)
        # Eval mode never uses the teacher, whatever the switch says.
        model.config.teacher_forcing = True
        model.eval()
        ev = model(x, teacher)
        ev_own = model(x)
        torch.testing.assert_close(ev.bit_logits, ev_own.bit_logits)


def test_state_dict_carries_keypoints_and_graph():
    cfg = small_config()
    kp = random_keypoints(cfg.num_keypoints, 5)
    model = KeypointNetSAT(cfg, kp)
    sd = model.state_dict()
    np.testing.assert_allclose(sd["keypoints_3d"].numpy(), kp, rtol=1e-6)
    assert sd["neighbours"].shape == (cfg.num_keypoints, cfg.knn)
    assert torch.all(sd["neighbours"][:, 0] == torch.arange(cfg.num_keypoints))


def test_bad_inputs_raise():
    cfg = small_config()
    with pytest.raises(ValueError, match="keypoints_3d"):
        KeypointNetSAT(cfg, random_keypoints(cfg.num_keypoints + 1))
    model = _model(cfg)
    with pytest.raises(ValueError, match="images"):
        model(torch.randn(1, 3, 32, 32))
    with pytest.raises(ValueError, match="teacher_codes"):
        model(torch.randn(1, 3, 64, 64), torch.zeros(1, cfg.num_keypoints, 2, 3))


@pytest.mark.parametrize(
    "overrides,field",
    [
        ({"gnn": "gat"}, "gnn"),
        ({"crop_size": 100}, "crop_size"),
        ({"levels": 2, "initial_bits": 3}, "initial_bits"),
        ({"crop_size": 64, "levels": 7}, "levels"),
        ({"node_dim": 30, "num_heads": 4}, "num_heads"),
        ({"widths": [8, 16, 32]}, "widths"),
        ({"decoding": "soft"}, "decoding"),
    ],
)
def test_config_validation(overrides, field):
    with pytest.raises(ValueError, match=field):
        small_config(**overrides)


@pytest.mark.parametrize("embed_stride", [32, 16, 8])
def test_embedding_map_stride_sets_the_embedding_size(gnn, embed_stride):
    """Keypoint embeddings come from the chosen map: (S / stride)^2 cells, and the image
    reaches the initial node features through it (a different crop changes them)."""
    cfg = small_config(gnn=gnn, crop_size=64, embed_stride=embed_stride)
    model = _model(cfg).eval()
    cells = (64 // embed_stride) ** 2
    assert model.node_proj.in_features == cells
    expected_in = (model.backbone.out_channels[-1] if embed_stride == 32
                   else model.decoder.out_channels[embed_stride])
    assert model.node_conv.in_channels == expected_in
    with torch.no_grad():
        a = model(torch.randn(2, 3, 64, 64)).roi_logits
        b = model(torch.randn(2, 3, 64, 64)).roi_logits
    assert a.shape == (2, cfg.num_keypoints) and not torch.allclose(a, b)
    with pytest.raises(ValueError, match="embed_stride"):
        small_config(embed_stride=4)
