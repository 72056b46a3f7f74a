"""Tests for minizero/vit.py (DINO's ViT) and DINOSAUR on it, against DINO's own code's outputs.

data/reference/dino_vit_reference.pt was written by benchmarks/record_dino_reference.py with DINO's and DINOv2's own
vision_transformer.py: a small ViT of each in its published key layout, two inputs, and each one's last-block patch
tokens for them.
"""
import os

import numpy as np
import pytest
import torch

from minizero.pretrain_slots import PretrainArgs, evaluate, EvaluateArgs, pretrain
from minizero.slots import DINOSAUR, DinosaurConfig, load_checkpoint, save_checkpoint, to_image
from minizero.vit import ViT, load_vit, sizes_of
from tests.test_slots import squares

REFERENCE = os.path.join(os.path.dirname(__file__), "..", "data", "reference", "dino_vit_reference.pt")


@pytest.fixture(scope="module")
def ref():
    return torch.load(REFERENCE, weights_only=True)


@pytest.fixture
def weights(tmp_path, ref):
    path = str(tmp_path / "dino_tiny.pth")
    torch.save(ref["state"], path)
    return path


@pytest.mark.parametrize("prefix", ["", "v2_"])   # DINO; DINOv2 with layer scale and 2 registers
def test_the_vit_computes_what_dinos_code_computes_on_its_grid_and_interpolated(tmp_path, ref, prefix):
    torch.save(ref[f"{prefix}state"], tmp_path / "vit.pth")
    vit = load_vit(str(tmp_path / "vit.pth"))
    assert (vit.patch, vit.grid, len(vit.blocks), vit.blocks[0].heads, vit.prefix) == (8, 4, 2, 1, 3 if prefix else 1)
    with torch.no_grad():
        torch.testing.assert_close(vit.features(ref["x32"]), ref[f"{prefix}out32"], atol=2e-5, rtol=1e-4)
        torch.testing.assert_close(vit.features(ref["x64"]), ref[f"{prefix}out64"], atol=2e-5, rtol=1e-4)  # interpolated
    assert not any(p.requires_grad for p in vit.parameters())


def test_published_checkpoint_layouts_load_and_the_paper_vit_has_its_sizes(tmp_path, ref):
    """DINO's training checkpoints nest the ViT ({'teacher': {'backbone.*', 'head.*'}}; 'module.' from DDP); the
    paper's ViT-B/8 (86M weights) is read from shapes alone."""
    nested = {"teacher": {f"module.backbone.{k}": v for k, v in ref["state"].items()} | {"module.head.w": torch.ones(3)}}
    torch.save(nested, tmp_path / "checkpoint.pth")
    with torch.no_grad():
        torch.testing.assert_close(load_vit(str(tmp_path / "checkpoint.pth")).features(ref["x32"]), ref["out32"],
                                   atol=2e-5, rtol=1e-4)
    with torch.device("meta"):  # DINO ViT-B/8's tensors, shapes only
        b8 = {"cls_token": torch.empty(1, 1, 768), "pos_embed": torch.empty(1, 785, 768),
              "patch_embed.proj.weight": torch.empty(768, 3, 8, 8), **{
                  f"blocks.{i}.{n}": torch.empty(s) for i in range(12)
                  for n, s in (("attn.qkv.weight", (2304, 768)), ("mlp.fc1.weight", (3072, 768)))}}
        sizes = sizes_of(b8)
        vit = ViT(**sizes)
    assert sizes == dict(dim=768, depth=12, patch=8, grid=28, mlp_dim=3072, registers=0, layer_scale=False,
                         mask_token=False)
    assert 85.5e6 < sum(p.numel() for p in vit.parameters()) < 86.5e6
    assert vit.blocks[0].heads == 12


def test_bad_weights_are_refused_with_where_to_get_dino_weights(tmp_path, ref):
    with pytest.raises(ValueError, match="no such file.*dl.fbaipublicfiles.com/dino"):
        load_vit(str(tmp_path / "nothing.pth"))
    torch.save({"conv.weight": torch.ones(2)}, tmp_path / "resnet.pth")
    with pytest.raises(ValueError, match="not a DINO / DINOv2 ViT state dict.*dl.fbaipublicfiles.com"):
        load_vit(str(tmp_path / "resnet.pth"))
    state = dict(ref["state"])
    del state["blocks.1.mlp.fc2.bias"]
    torch.save(state, tmp_path / "partial.pth")
    with pytest.raises(ValueError, match=r"missing \['blocks.1.mlp.fc2.bias'\]"):
        load_vit(str(tmp_path / "partial.pth"))
    torch.save(ref["state"], tmp_path / "whole.pth")
    (tmp_path / "cut.pth").write_bytes((tmp_path / "whole.pth").read_bytes()[:5000])
    with pytest.raises(ValueError, match="could not read ViT weights"):
        load_vit(str(tmp_path / "cut.pth"))
    with pytest.raises(ValueError, match="DinosaurConfig.backbone must be 'patch_ae', 'pixels' or 'vit'"):
        DINOSAUR(DinosaurConfig(backbone="timm:vit_small_patch8_224"))


def test_dinosaur_trains_on_vit_features_and_its_checkpoint_names_the_weights_file(tmp_path, ref, weights):
    cfg = DinosaurConfig(image_size=32, num_slots=4, slot_dim=16, mlp_dim=32, decoder_dim=32, decoder_layers=2,
                         backbone="vit", backbone_weights=weights, vit_image_size=32)
    torch.manual_seed(0)
    model = DINOSAUR(cfg)
    frames = to_image(squares(16)["frames"])
    assert model.features(frames).shape == (16, 16, 64)                       # 4 x 4 patches of the 32 px frame
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=3e-3)
    vit_before = {k: v.clone() for k, v in model.backbone.state_dict().items()}
    losses = []
    for _ in range(30):
        loss = model(frames)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.mean(losses[-5:]) < 0.7 * np.mean(losses[:5])
    assert all(torch.equal(v, model.backbone.state_dict()[k]) for k, v in vit_before.items())   # the ViT is frozen
    path = str(tmp_path / "dino_slots.pt")
    save_checkpoint(path, model.eval(), {"env": "Synthetic"})
    blob = torch.load(path, weights_only=True)
    assert not any(k.startswith("backbone.") for k in blob["state_dict"])    # the ViT stays in its file
    loaded, _ = load_checkpoint(path, expect="dinosaur")
    init = torch.randn(2, 4, 16)
    with torch.no_grad():
        torch.testing.assert_close(loaded.encode(frames[:2], init)[0], model.encode(frames[:2], init)[0])
    state = dict(ref["state"])
    state["norm.bias"] = state["norm.bias"] + 1                                # another ViT at the same path
    torch.save(state, weights)
    with pytest.raises(ValueError, match="pretrained on the ViT weights .* which are changed"):
        load_checkpoint(path)
    os.remove(weights)
    with pytest.raises(ValueError, match="which are not there"):
        load_checkpoint(path)


def test_pretrain_cli_builds_dinosaur_on_a_vit_at_the_size_asked(tmp_path, weights):
    frames = tmp_path / "frames.npz"
    np.savez(frames, **squares(24, size=32))
    out = str(tmp_path / "vit_slots.pt")
    pretrain(PretrainArgs(env="Synthetic", model="dinosaur", backbone="vit", backbone_weights=weights,
                          vit_image_size=64, num_slots=4, slot_dim=16, steps=2, batch_size=4, eval_every=2,
                          frames_path=str(frames), out=out, device="cpu"))
    model, meta = load_checkpoint(out, expect="dinosaur")
    assert meta["steps"] == 2 and model.cfg.vit_image_size == 64
    assert model.features(torch.zeros(1, 3, 32, 32)).shape == (1, 64, 64)     # 32 px frames read at 64 px: 8 x 8
    assert 0 <= evaluate(EvaluateArgs(checkpoint=out, frames_path=str(frames), episodes=2, device="cpu"))["mbo"] <= 1
