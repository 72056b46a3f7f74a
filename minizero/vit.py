"""The frozen ViT under DINOSAUR's slots (paper appendix B: DINO ViT-B/8 at 224 px, 784 patch tokens of dim 768).

A Vision Transformer (Dosovitskiy et al. 2021) as DINO (Caron et al. 2021) and DINOv2 (Oquab et al. 2024) publish it:

    x_0 = [cls; (registers;) patches(image) W_e] + pos          patches: p x p, stride p (a conv)
    x_l = x'_l + MLP(LN(x'_l)),  x'_l = x_{l-1} + Attn(LN(x_{l-1}))   (DINOv2: each branch scaled by a learned gamma)
    Attn(x) = softmax(q k^T / sqrt(64)) v, multi-head with 64 dims per head;  MLP = Linear, GELU, Linear (4x wide)

Every size is read from the weights file, whose keys are those of the published checkpoints (the .pth files of
github.com/facebookresearch/dino and /dinov2, also timm's ViT names): `cls_token`, `pos_embed`,
`patch_embed.proj.*`, `blocks.<i>.{norm1, attn.qkv, attn.proj, norm2, mlp.fc1, mlp.fc2}.*`, `norm.*` (DINOv2 adds
`blocks.<i>.ls1.gamma`, `ls2.gamma`, `register_tokens`, `mask_token`). The position embedding is interpolated
(bicubic, as DINO does) from the grid it was trained on to the input's. DINOSAUR reads the patch tokens of the
last block (before the final LayerNorm): `features`.

Where to get weights (any of these files works as `--backbone-weights`):
    https://dl.fbaipublicfiles.com/dino/dino_vitbase8_pretrain/dino_vitbase8_pretrain.pth   (ViT-B/8, the paper's)
    https://dl.fbaipublicfiles.com/dino/dino_deitsmall8_pretrain/dino_deitsmall8_pretrain.pth   (ViT-S/8, 4x cheaper)
    https://dl.fbaipublicfiles.com/dinov2/dinov2_vits14/dinov2_vits14_pretrain.pth   (DINOv2 ViT-S/14)

Run the tests: `pytest tests/test_vit.py`.
"""
from __future__ import annotations

import math
import os

import torch
import torch.nn as nn
import torch.nn.functional as F

HEAD_DIM = 64  # every DINO / DINOv2 ViT (S, B, L, g) has 64 dims per attention head
WEIGHTS_HELP = ("download published DINO weights, e.g. "
                "https://dl.fbaipublicfiles.com/dino/dino_vitbase8_pretrain/dino_vitbase8_pretrain.pth (ViT-B/8, the "
                "paper's) or .../dino_deitsmall8_pretrain/dino_deitsmall8_pretrain.pth (ViT-S/8), and pass the file")


class Block(nn.Module):
    """Pre-norm transformer block; `layer_scale` adds DINOv2's per-channel gammas on both residual branches."""

    def __init__(self, dim: int, mlp_dim: int, layer_scale: bool):
        super().__init__()
        self.heads = dim // HEAD_DIM
        self.norm1, self.norm2 = nn.LayerNorm(dim, eps=1e-6), nn.LayerNorm(dim, eps=1e-6)
        self.attn = nn.Module()
        self.attn.qkv, self.attn.proj = nn.Linear(dim, 3 * dim), nn.Linear(dim, dim)
        self.mlp = nn.Module()
        self.mlp.fc1, self.mlp.fc2 = nn.Linear(dim, mlp_dim), nn.Linear(mlp_dim, dim)
        if layer_scale:
            self.ls1, self.ls2 = nn.Module(), nn.Module()
            self.ls1.gamma, self.ls2.gamma = nn.Parameter(torch.ones(dim)), nn.Parameter(torch.ones(dim))

    def attention(self, x):                                                    # [B, N, C] -> [B, N, C]
        B, N, C = x.shape
        q, k, v = self.attn.qkv(x).reshape(B, N, 3, self.heads, HEAD_DIM).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(q, k, v)                          # softmax(q k^T / sqrt(64)) v
        return self.attn.proj(out.transpose(1, 2).reshape(B, N, C))

    def forward(self, x):
        g1, g2 = (self.ls1.gamma, self.ls2.gamma) if hasattr(self, "ls1") else (1.0, 1.0)
        x = x + g1 * self.attention(self.norm1(x))
        return x + g2 * self.mlp.fc2(F.gelu(self.mlp.fc1(self.norm2(x))))


class ViT(nn.Module):
    """A DINO / DINOv2 ViT whose sizes are those of a state dict in the published layout (see the module doc)."""

    def __init__(self, dim: int, depth: int, patch: int, grid: int, mlp_dim: int, registers: int = 0,
                 layer_scale: bool = False, mask_token: bool = False):
        super().__init__()
        if dim % HEAD_DIM:
            raise ValueError(f"ViT width {dim} is not a multiple of {HEAD_DIM} (dims per head in DINO's ViTs)")
        self.patch, self.grid = patch, grid                                    # grid: the pos_embed's side
        self.patch_embed = nn.Module()
        self.patch_embed.proj = nn.Conv2d(3, dim, patch, stride=patch)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + grid * grid, dim))
        if registers:
            self.register_tokens = nn.Parameter(torch.zeros(1, registers, dim))
        if mask_token:  # DINOv2's checkpoints hold it (masked-image training); unused here
            self.mask_token = nn.Parameter(torch.zeros(1, dim))
        self.blocks = nn.ModuleList(Block(dim, mlp_dim, layer_scale) for _ in range(depth))
        self.norm = nn.LayerNorm(dim, eps=1e-6)
        self.prefix = 1 + registers                                            # tokens before the patches

    def position_embedding(self, side: int) -> torch.Tensor:
        """[1, 1 + side^2, dim]: the trained grid's patch embeddings resized (bicubic) to side x side, as the
        published models do it: DINO and DINOv2 by a scale factor of (side + 0.1) / grid (the 0.1 keeps the output
        side from rounding down), DINOv2 with registers to the size itself, antialiased."""
        cls, grid = self.pos_embed[:, :1], self.pos_embed[:, 1:]
        if side != self.grid:
            g = grid.reshape(1, self.grid, self.grid, -1).permute(0, 3, 1, 2)
            if self.prefix > 1:
                g = F.interpolate(g, size=(side, side), mode="bicubic", antialias=True)
            else:
                scale = (side + 0.1) / self.grid
                g = F.interpolate(g, scale_factor=(scale, scale), mode="bicubic")
            grid = g.permute(0, 2, 3, 1).reshape(1, side * side, -1)
        return torch.cat([cls, grid], dim=1)

    def features(self, image: torch.Tensor) -> torch.Tensor:
        """ImageNet-normalised [B, 3, H, W] (H = W, a multiple of the patch) -> last block's patch tokens [B, N, dim]."""
        if image.shape[-1] % self.patch or image.shape[-1] != image.shape[-2]:
            raise ValueError(f"ViT input must be square with a side that is a multiple of the patch {self.patch}, "
                             f"got {tuple(image.shape[-2:])}")
        x = self.patch_embed.proj(image).flatten(2).transpose(1, 2)           # [B, N, dim]
        x = torch.cat([self.cls_token.expand(len(x), -1, -1), x], dim=1) + self.position_embedding(
            image.shape[-1] // self.patch)
        if hasattr(self, "register_tokens"):                                   # DINOv2 with registers: no position
            x = torch.cat([x[:, :1], self.register_tokens.expand(len(x), -1, -1), x[:, 1:]], dim=1)
        for block in self.blocks:
            x = block(x)
        return x[:, self.prefix:]


def sizes_of(state: dict) -> dict:
    """ViT's constructor arguments read from a state dict in the published layout."""
    need = ("cls_token", "pos_embed", "patch_embed.proj.weight", "blocks.0.attn.qkv.weight", "blocks.0.mlp.fc1.weight")
    missing = [k for k in need if k not in state]
    if missing:
        raise ValueError(f"not a DINO / DINOv2 ViT state dict: no {', '.join(missing)} (keys like "
                         f"{', '.join(list(state)[:3])}); {WEIGHTS_HELP}")
    dim, patch = state["cls_token"].shape[-1], state["patch_embed.proj.weight"].shape[-1]
    grid = math.isqrt(state["pos_embed"].shape[1] - 1)
    depth = 1 + max(int(k.split(".")[1]) for k in state if k.startswith("blocks."))
    return dict(dim=dim, depth=depth, patch=patch, grid=grid, mlp_dim=state["blocks.0.mlp.fc1.weight"].shape[0],
                registers=state["register_tokens"].shape[1] if "register_tokens" in state else 0,
                layer_scale="blocks.0.ls1.gamma" in state, mask_token="mask_token" in state)


def load_vit(path: str) -> ViT:
    """The ViT of a local weights file (a published DINO / DINOv2 .pth, or a {'teacher': ...} / {'model': ...}
    training checkpoint holding one), every weight checked against the architecture, frozen, in eval mode."""
    if not path or not os.path.isfile(path):
        raise ValueError(f"ViT weights {path!r}: no such file; {WEIGHTS_HELP}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ValueError(f"could not read ViT weights {path!r} ({type(e).__name__}: {e}); {WEIGHTS_HELP}") from e
    for key in ("teacher", "model", "state_dict"):  # DINO's training checkpoints nest the weights
        if isinstance(state, dict) and key in state and isinstance(state[key], dict):
            state = state[key]
    state = {k.removeprefix("module.").removeprefix("backbone."): v for k, v in state.items()}
    state = {k: v for k, v in state.items() if not k.startswith("head.")}   # DINO's projection head is not used
    vit = ViT(**sizes_of(state))
    result = vit.load_state_dict(state, strict=False)
    if result.missing_keys or result.unexpected_keys:
        raise ValueError(f"ViT weights {path!r} do not match the ViT layout: missing {result.missing_keys[:4]}, "
                         f"unexpected {result.unexpected_keys[:4]}; {WEIGHTS_HELP}")
    return vit.requires_grad_(False).eval()
