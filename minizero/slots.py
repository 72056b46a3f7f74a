"""Slots extractor (paper §4.1, appendices A and B): Slot Attention, SLATE and DINOSAUR, pretrained then frozen.

An image o_t becomes an unordered set of K slot vectors s_t = {s^1_t, ..., s^K_t}. Slot Attention (Locatello et
al. 2020) lets K slots compete for N input features:

    attn = softmax_over_slots(q(slots) k(inputs)^T / sqrt(D)),   updates = weighted_mean_over_inputs(attn, v(inputs))
    slots = slots' + MLP(LN(slots')),  slots' = GRU(updates, slots)                    (3 iterations)

SLATE (Singh et al. 2022) trains it by predicting discrete dVAE tokens of the image with a transformer decoder
that cross-attends to the slots (loss = dVAE MSE + token cross-entropy). DINOSAUR (Seitzer et al. 2023) instead
reconstructs frozen backbone patch features with an MLP decoder whose alpha channel is softmaxed over slots.
To keep slot order through an episode the paper starts Slot Attention at step t+1 from the slots of step t
(`SlotAttention.forward(inputs, slots=...)`; `SlotsExtractor.step` does this, `reset` starts fresh).

Pretraining, evaluation and attention figures: pretrain_slots.py. Run:
    python minizero/pretrain_slots.py pretrain --env ObjectReaching --model slate --minutes 45
    python minizero/pretrain_slots.py evaluate --checkpoint data/slots/ObjectReaching_slate.pt
"""
from __future__ import annotations

import os
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from minizero.common import atomic_torch_save, file_sha256, pick_device
from minizero.vit import load_vit

CHECKPOINT_FORMAT = "minizero.slots/1"
# K = objects + background, the robot counting as objects; ObjectReaching: 10, as OCRL and the authors use for
# CausalWorld (the moving finger, 4 cubes, the two fixed fingers, the stage and the background, with slots to spare).
DEFAULT_SLOTS = {"ObjectReaching": 10, "Shapes2D": 6, "BlockLifting": 4}


def to_image(obs) -> torch.Tensor:
    """uint8 [B, H, W, 3] (numpy or torch) -> float [B, 3, H, W] in [0, 1]."""
    if isinstance(obs, np.ndarray) and not obs.flags.writeable:  # a read-only view of an env's frame
        obs = obs.copy()
    obs = torch.as_tensor(obs)
    if obs.dtype != torch.uint8 or obs.ndim != 4 or obs.shape[-1] != 3:
        raise ValueError(f"expected observations as uint8 [B, H, W, 3], got {obs.dtype} {tuple(obs.shape)}; "
                         "stack env observations with np.stack(obs_list) (add a batch axis for one image)")
    return obs.permute(0, 3, 1, 2).float() / 255.0


# ----------------------------------------------------------------------------------------------------------------
# Slot Attention
# ----------------------------------------------------------------------------------------------------------------
class SlotAttention(nn.Module):
    """init 'sampled' (the paper's): fresh slots are mu + sigma * noise, one distribution for all K. 'learned'
    (BO-QSA, Jia et al. 2023): K learned starting slots, so slot k can specialise (e.g. the background or the robot),
    and only the last iteration's gradient reaches them (straight-through), which steadies their training."""

    def __init__(self, input_dim: int, num_slots: int, slot_dim: int, mlp_dim: int, iters: int = 3, eps: float = 1e-8,
                 init: str = "sampled"):
        super().__init__()
        if init not in ("sampled", "learned"):
            raise ValueError(f"slot init {init!r} is not known; choose 'sampled' or 'learned'")
        self.num_slots, self.slot_dim, self.iters, self.eps, self.init = num_slots, slot_dim, iters, eps, init
        self.norm_inputs, self.norm_slots, self.norm_mlp = nn.LayerNorm(input_dim), nn.LayerNorm(slot_dim), nn.LayerNorm(slot_dim)
        self.to_q = nn.Linear(slot_dim, slot_dim, bias=False)
        self.to_k = nn.Linear(input_dim, slot_dim, bias=False)
        self.to_v = nn.Linear(input_dim, slot_dim, bias=False)
        self.gru = nn.GRUCell(slot_dim, slot_dim)
        self.mlp = nn.Sequential(nn.Linear(slot_dim, mlp_dim), nn.ReLU(), nn.Linear(mlp_dim, slot_dim))
        if init == "learned":
            self.queries = nn.Parameter(nn.init.xavier_uniform_(torch.empty(1, num_slots, slot_dim)))
        else:
            self.mu = nn.Parameter(nn.init.xavier_uniform_(torch.empty(1, 1, slot_dim)))
            self.log_sigma = nn.Parameter(nn.init.xavier_uniform_(torch.empty(1, 1, slot_dim)))

    def init_slots(self, batch_size: int) -> torch.Tensor:
        """Fresh slots [B, K, D]: mu + sigma * N(0, 1), or the K learned ones."""
        if self.init == "learned":
            return self.queries.expand(batch_size, -1, -1)
        noise = torch.randn(batch_size, self.num_slots, self.slot_dim, device=self.mu.device)
        return self.mu + self.log_sigma.exp() * noise

    def attend(self, slots, k, v):
        """One competition step: attention [B, K, N] (softmax over slots) and updates [B, K, D]."""
        q = self.to_q(self.norm_slots(slots))                                   # [B, K, D]
        logits = torch.einsum("bkd,bnd->bkn", q, k) * self.slot_dim ** -0.5     # [B, K, N]
        attn = logits.softmax(dim=1) + self.eps                                 # slots compete for each input
        updates = torch.einsum("bkn,bnd->bkd", attn / attn.sum(dim=2, keepdim=True), v)  # weighted mean
        return attn, updates

    def forward(self, inputs: torch.Tensor, slots: torch.Tensor | None = None, iters: int | None = None):
        """inputs [B, N, C]; slots [B, K, D] to start from (None = init_slots). Returns slots, attn [B, K, N]."""
        B = inputs.shape[0]
        straight_through = slots is None and self.init == "learned" and torch.is_grad_enabled()  # BO-QSA training
        slots = start = self.init_slots(B) if slots is None else slots
        if slots.shape != (B, self.num_slots, self.slot_dim):
            raise ValueError(f"initial slots must be [B={B}, K={self.num_slots}, D={self.slot_dim}], got {tuple(slots.shape)}")
        inputs = self.norm_inputs(inputs)
        k, v = self.to_k(inputs), self.to_v(inputs)                             # [B, N, D]
        iters = self.iters if iters is None else iters
        attn = self.attend(slots, k, v)[0] if iters == 0 else None
        for i in range(iters):
            if straight_through and i == iters - 1:  # forward: these slots; backward: into the learned ones
                slots = slots.detach() + start - start.detach()
            attn, updates = self.attend(slots, k, v)
            slots = self.gru(updates.reshape(-1, self.slot_dim), slots.reshape(-1, self.slot_dim)).reshape(slots.shape)
            slots = slots + self.mlp(self.norm_mlp(slots))
        return slots, attn


def grid_masks(masks: torch.Tensor, size: int) -> torch.Tensor:
    """Masks on the token grid [B, K, N] -> image resolution [B, K, size, size]. Bilinear keeps sum_k = 1."""
    B, K, N = masks.shape
    side = int(round(N ** 0.5))
    masks = masks.reshape(B, K, side, side)
    return F.interpolate(masks, size=(size, size), mode="bilinear", align_corners=False) if side != size else masks


# ----------------------------------------------------------------------------------------------------------------
# SLATE (appendix A)
# ----------------------------------------------------------------------------------------------------------------
@dataclass
class SlateConfig:
    """SLATE sizes. Paper (appendix A): vocab 4096, slot dim 192, MLP 192, decoder 4 layers x 4 heads x 192."""
    image_size: int = 64
    """input side in pixels; the dVAE gives (image_size / 4)^2 tokens"""
    vocab_size: int = 128
    """dVAE codebook size (paper 4096; 128 is plenty for flat-coloured sim scenes and much cheaper)"""
    num_slots: int = 6
    """K: the maximum number of objects plus background"""
    slot_dim: int = 64
    """D (paper 192)"""
    mlp_dim: int = 128
    """Slot Attention MLP hidden size (paper 192)"""
    iters: int = 3
    """Slot Attention iterations (paper 3)"""
    d_model: int = 64
    """token embedding / decoder width (paper 192)"""
    num_layers: int = 2
    """decoder layers (paper 4)"""
    num_heads: int = 4
    """decoder heads (paper 4)"""
    dropout: float = 0.1
    """decoder dropout (paper 0.1)"""
    encoder: str = "tokens"
    """Slot Attention input: 'tokens' = dVAE token embeddings (official SLATE, 16x16 masks) or 'cnn' = a small CNN
    at stride 2 (32x32 masks; STEVE/OCRL use a full-resolution CNN). 16x16 masks cap FG-ARI on small objects"""
    slot_init: str = "sampled"
    """fresh slots: 'sampled' (paper) or 'learned' (BO-QSA; see SlotAttention)"""


def conv_block(cin: int, cout: int, k: int, stride: int = 1, pad: int = 0) -> nn.Module:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, pad), nn.ReLU())


class DVAE(nn.Module):
    """Discrete VAE: 4x4 stride-4 conv + 1x1 convs to vocab logits per 4x4 patch; decoder back to pixels [SLATE]."""

    def __init__(self, vocab_size: int, hidden: int = 64):
        super().__init__()
        self.encoder = nn.Sequential(conv_block(3, hidden, 4, 4), conv_block(hidden, hidden, 1), conv_block(hidden, hidden, 1),
                                     nn.Conv2d(hidden, vocab_size, 1))
        # CPU change: decode each 4x4 patch at token resolution (PixelShuffle last); no full-resolution convs.
        self.decoder = nn.Sequential(conv_block(vocab_size, hidden, 1), conv_block(hidden, hidden, 3, 1, 1),
                                     conv_block(hidden, hidden, 1), nn.Conv2d(hidden, 3 * 16, 1), nn.PixelShuffle(4))


class DecoderBlock(nn.Module):
    """Pre-LN transformer decoder block: causal self-attention, cross-attention to slots, MLP (dropout on residuals)."""

    def __init__(self, d: int, heads: int, dropout: float):
        super().__init__()
        self.heads = heads
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.qkv, self.self_out = nn.Linear(d, 3 * d, bias=False), nn.Linear(d, d, bias=False)
        self.q, self.kv, self.cross_out = nn.Linear(d, d, bias=False), nn.Linear(d, 2 * d, bias=False), nn.Linear(d, d, bias=False)
        self.mlp = nn.Sequential(nn.Linear(d, 4 * d), nn.GELU(), nn.Linear(4 * d, d))
        self.drop = nn.Dropout(dropout)

    def split(self, x):                                                        # [B, T, d] -> [B, heads, T, d / heads]
        return x.unflatten(-1, (self.heads, -1)).transpose(1, 2)

    def forward(self, x, memory):                                              # x [B, N, d], memory [B, K, d]
        q, k, v = self.qkv(self.norm1(x)).chunk(3, -1)
        att = F.scaled_dot_product_attention(self.split(q), self.split(k), self.split(v), is_causal=True)
        x = x + self.drop(self.self_out(att.transpose(1, 2).flatten(2)))
        k, v = self.kv(memory).chunk(2, -1)
        att = F.scaled_dot_product_attention(self.split(self.q(self.norm2(x))), self.split(k), self.split(v))
        x = x + self.drop(self.cross_out(att.transpose(1, 2).flatten(2)))
        return x + self.drop(self.mlp(self.norm3(x)))


class SLATE(nn.Module):
    def __init__(self, cfg: SlateConfig):
        super().__init__()
        self.cfg = cfg
        n_tokens = (cfg.image_size // 4) ** 2
        self.dvae = DVAE(cfg.vocab_size)
        self.dictionary = nn.Linear(cfg.vocab_size, cfg.d_model, bias=False)  # token id -> embedding
        self.bos = nn.Parameter(torch.zeros(1, 1, cfg.d_model))
        self.pos = nn.Parameter(torch.randn(1, n_tokens, cfg.d_model) * 0.02)
        # Slot Attention reads token embeddings + learned positions (official SLATE), after LN + MLP.
        if cfg.encoder == "cnn":                                               # [B, 3, H, W] -> [B, d, H/2, W/2]
            self.cnn = nn.Sequential(conv_block(3, 64, 5, 2, 2), conv_block(64, 64, 3, 1, 1), nn.Conv2d(64, cfg.d_model, 1))
            self.cnn_pos = nn.Parameter(torch.randn(1, (cfg.image_size // 2) ** 2, cfg.d_model) * 0.02)
        elif cfg.encoder != "tokens":
            raise ValueError(f"SlateConfig.encoder must be 'tokens' or 'cnn', got {cfg.encoder!r}")
        self.input_mlp = nn.Sequential(nn.LayerNorm(cfg.d_model), nn.Linear(cfg.d_model, cfg.d_model), nn.ReLU(),
                                       nn.Linear(cfg.d_model, cfg.d_model))
        self.slot_attention = SlotAttention(cfg.d_model, cfg.num_slots, cfg.slot_dim, cfg.mlp_dim, cfg.iters,
                                            init=cfg.slot_init)
        self.slot_proj = nn.Linear(cfg.slot_dim, cfg.d_model, bias=False)
        self.decoder = nn.ModuleList([DecoderBlock(cfg.d_model, cfg.num_heads, cfg.dropout) for _ in range(cfg.num_layers)])
        self.head = nn.Sequential(nn.LayerNorm(cfg.d_model), nn.Linear(cfg.d_model, cfg.vocab_size, bias=False))

    def tokens(self, image: torch.Tensor) -> torch.Tensor:
        """Deterministic dVAE tokens (argmax): image [B, 3, H, W] -> one-hot [B, N, V]."""
        logits = self.dvae.encoder(image)                                       # [B, V, h, w]
        return F.one_hot(logits.argmax(1).flatten(1), self.cfg.vocab_size).float()  # [B, N, V]

    def encode(self, image: torch.Tensor, slots: torch.Tensor | None = None, z_hard: torch.Tensor | None = None):
        """image [B, 3, H, W] -> slots [B, K, D], masks [B, K, N] (Slot Attention attention over tokens)."""
        if self.cfg.encoder == "cnn":
            inputs = self.input_mlp(self.cnn(image).flatten(2).transpose(1, 2) + self.cnn_pos)  # [B, HW/4, d]
        else:
            z_hard = self.tokens(image) if z_hard is None else z_hard
            inputs = self.input_mlp(self.dictionary(z_hard) + self.pos)         # [B, N, d]
        slots, attn = self.slot_attention(inputs, slots)
        return slots, attn

    def forward(self, image: torch.Tensor, tau: float = 1.0, slots: torch.Tensor | None = None) -> dict:
        """Training pass: loss = dVAE MSE (summed per image) + token cross-entropy (summed per image). slots: the
        previous frame's slots to start Slot Attention from (None = fresh)."""
        B = image.shape[0]
        logits = F.log_softmax(self.dvae.encoder(image), dim=1)                 # [B, V, h, w]
        noisy = logits - torch.empty_like(logits).exponential_().log()         # + Gumbel(0, 1) noise, shared below
        recon = self.dvae.decoder((noisy / tau).softmax(1))                     # relaxed sample -> [B, 3, H, W]
        mse = ((image - recon) ** 2).sum() / B
        z_hard = F.one_hot(noisy.argmax(1).flatten(1), self.cfg.vocab_size).float()  # hard sample, no grad [B, N, V]
        slots, attn = self.encode(image, slots, z_hard=z_hard)
        emb = self.dictionary(z_hard)                                           # [B, N, d]
        tgt = torch.cat([self.bos.expand(B, -1, -1), emb[:, :-1]], 1) + self.pos  # teacher forcing, shifted by one
        memory = self.slot_proj(slots)                                          # [B, K, d]
        for block in self.decoder:
            tgt = block(tgt, memory)                                            # [B, N, d]
        ce = -(z_hard * F.log_softmax(self.head(tgt), -1)).sum() / B
        return {"loss": mse + ce, "mse": mse, "ce": ce, "recon": recon, "slots": slots, "masks": attn}


# ----------------------------------------------------------------------------------------------------------------
# DINOSAUR (appendix B)
# ----------------------------------------------------------------------------------------------------------------
@dataclass
class DinosaurConfig:
    """DINOSAUR sizes. Paper (appendix B): ViT-B/8 features (768), 5 slots x 64, MLP decoder 4 x 1024."""
    image_size: int = 64
    """input side in pixels"""
    num_slots: int = 6
    """K"""
    slot_dim: int = 64
    """D (paper 64)"""
    mlp_dim: int = 128
    """Slot Attention MLP hidden size (paper 512)"""
    iters: int = 3
    """Slot Attention iterations"""
    slot_init: str = "sampled"
    """fresh slots: 'sampled' (paper) or 'learned' (BO-QSA; see SlotAttention)"""
    decoder_dim: int = 128
    """decoder MLP hidden size (paper 1024; it runs K x N times per image, the CPU cost)"""
    decoder_layers: int = 3
    """decoder MLP layers (paper 4)"""
    backbone: str = "patch_ae"
    """'patch_ae' = our own conv patch autoencoder pretrained on the env's frames (NOT DINO); 'pixels' = the image's
    own patch_size x patch_size pixel patches (NOT DINO: the decoder reconstructs pixels, and a small trainable
    CNN plus a soft position embedding feeds Slot Attention); or 'vit' = a DINO / DINOv2 ViT from backbone_weights
    (vit.py; the paper's: DINO ViT-B/8 at 224 px)"""
    patch_size: int = 2
    """pixel patch side for backbone 'pixels' (2: 32x32 masks at 64 px)"""
    backbone_weights: str = ""
    """backbone 'vit': a local DINO / DINOv2 weights file (.pth, vit.py says where to get one)"""
    vit_image_size: int = 224
    """backbone 'vit': frames are resized (bilinear) to this side before the ViT (paper: 224, 784 tokens of ViT-B/8)"""
    feature_dim: int = 64
    """backbone feature size (patch_ae width; a ViT's is its own)"""


class PatchAutoencoder(nn.Module):
    """Stand-in backbone (NOT DINO): 4x4-patch conv encoder trained by pixel reconstruction on the env's frames."""

    def __init__(self, feature_dim: int = 64):
        super().__init__()
        self.encoder = nn.Sequential(conv_block(3, 64, 4, 4), conv_block(64, 64, 3, 1, 1), conv_block(64, 64, 3, 1, 1),
                                     nn.Conv2d(64, feature_dim, 1))                  # [B, F, H/4, W/4]
        self.decoder = nn.Sequential(conv_block(feature_dim, 64, 3, 1, 1), nn.Conv2d(64, 3 * 16, 1), nn.PixelShuffle(4))

    def forward(self, image):                                                  # [B, 3, H, W] -> [B, N, F]
        return self.encoder(image).flatten(2).transpose(1, 2)


class PixelPatches(nn.Module):
    """Stand-in backbone (NOT DINO): the image's own non-overlapping p x p pixel patches as features."""

    def __init__(self, patch: int):
        super().__init__()
        self.patch = patch

    def forward(self, image):                                                  # [B, 3, H, W] -> [B, N, 3 p^2]
        return F.unfold(image, self.patch, stride=self.patch).transpose(1, 2)


class ViTBackbone(nn.Module):
    """A frozen DINO / DINOv2 ViT (vit.py) from a local weights file: frames resized to `size`, ImageNet-normalised,
    the last block's patch tokens out. Its weights stay in their file: slot checkpoints hold the file's path and
    sha256, not the ViT."""

    def __init__(self, weights: str, size: int):
        super().__init__()
        self.vit, self.size = load_vit(weights), size
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1), persistent=False)

    def forward(self, image):                                                  # [B, 3, H, W] -> [B, N, F]
        if image.shape[-1] != self.size:
            image = F.interpolate(image, size=(self.size, self.size), mode="bilinear", align_corners=False)
        return self.vit.features((image - self.mean) / self.std)


class DINOSAUR(nn.Module):
    def __init__(self, cfg: DinosaurConfig):
        super().__init__()
        self.cfg = cfg
        if cfg.backbone == "patch_ae":
            self.backbone = PatchAutoencoder(cfg.feature_dim)
        elif cfg.backbone == "pixels":
            self.backbone = PixelPatches(cfg.patch_size)
        elif cfg.backbone == "vit":
            self.backbone = ViTBackbone(cfg.backbone_weights, cfg.vit_image_size)
        else:
            raise ValueError(f"DinosaurConfig.backbone must be 'patch_ae', 'pixels' or 'vit', got {cfg.backbone!r}")
        self.backbone.requires_grad_(False)                                    # frozen features are the target
        with torch.no_grad():
            n, fdim = self.backbone(torch.zeros(1, 3, cfg.image_size, cfg.image_size)).shape[1:]
        self.feature_dim = fdim
        if cfg.backbone != "pixels":
            self.input_mlp = nn.Sequential(nn.LayerNorm(fdim), nn.Linear(fdim, cfg.slot_dim), nn.ReLU(),
                                           nn.Linear(cfg.slot_dim, cfg.slot_dim))
            self.dec_pos = nn.Parameter(torch.randn(1, 1, n, cfg.slot_dim) * 0.02)
        else:  # raw pixels know neither position nor context: a CNN + positions instead
            p, d = cfg.patch_size, cfg.slot_dim
            self.pixel_encoder = nn.Sequential(conv_block(3, 64, 5, 1, 2), conv_block(64, 64, 3, p, 1), nn.Conv2d(64, d, 1))
            # Slot Attention's soft position embedding: a linear map of (y, x, 1 - y, 1 - x), for encoder and decoder
            side = torch.linspace(0, 1, cfg.image_size // p)
            y, x = torch.meshgrid(side, side, indexing="ij")
            self.register_buffer("grid", torch.stack([y, x, 1 - y, 1 - x], -1).reshape(1, n, 4), persistent=False)
            self.input_pos, self.output_pos = nn.Linear(4, d), nn.Linear(4, d)
        self.slot_attention = SlotAttention(cfg.slot_dim, cfg.num_slots, cfg.slot_dim, cfg.mlp_dim, cfg.iters,
                                            init=cfg.slot_init)
        layers, d = [], cfg.slot_dim
        for _ in range(cfg.decoder_layers - 1):
            layers += [nn.Linear(d, cfg.decoder_dim), nn.ReLU()]
            d = cfg.decoder_dim
        self.decoder = nn.Sequential(*layers, nn.Linear(d, fdim + 1))          # features + alpha per patch

    def features(self, image):
        with torch.no_grad():
            return self.backbone(image)                                        # [B, N, F]

    def decode(self, slots):
        """Broadcast each slot to every patch; alpha softmaxed over slots mixes the per-slot feature predictions."""
        pos = self.output_pos(self.grid).unsqueeze(1) if self.cfg.backbone == "pixels" else self.dec_pos
        out = self.decoder(slots.unsqueeze(2) + pos)                           # [B, K, N, F + 1]
        alpha = out[..., -1].softmax(dim=1)                                    # [B, K, N]
        return (alpha.unsqueeze(-1) * out[..., :-1]).sum(1), alpha             # [B, N, F], [B, K, N]

    def slot_inputs(self, image, features):
        if self.cfg.backbone == "pixels":
            return self.pixel_encoder(image).flatten(2).transpose(1, 2) + self.input_pos(self.grid)   # [B, N, D]
        return self.input_mlp(features)

    def encode(self, image, slots=None):
        slots, _ = self.slot_attention(self.slot_inputs(image, self.features(image)), slots)
        return slots, self.decode(slots)[1]

    def forward(self, image, tau: float = 1.0, slots: torch.Tensor | None = None) -> dict:
        target = self.features(image)
        slots, _ = self.slot_attention(self.slot_inputs(image, target), slots)
        recon, alpha = self.decode(slots)
        mse = F.mse_loss(recon, target)
        return {"loss": mse, "mse": mse, "slots": slots, "masks": alpha}


# ----------------------------------------------------------------------------------------------------------------
# Checkpoints and the frozen extractor the agent uses
# ----------------------------------------------------------------------------------------------------------------
MODELS = {"slate": (SLATE, SlateConfig), "dinosaur": (DINOSAUR, DinosaurConfig)}


def save_checkpoint(path: str, model: nn.Module, meta: dict | None = None) -> None:
    """Atomic write (minizero.common): a killed run never leaves half a checkpoint."""
    name = "slate" if isinstance(model, SLATE) else "dinosaur"
    state, meta = model.state_dict(), dict(meta or {})
    if name == "dinosaur" and isinstance(model.backbone, ViTBackbone):  # the ViT stays in its own file
        state = {k: v for k, v in state.items() if not k.startswith("backbone.")}
        meta["backbone_sha256"] = file_sha256(model.cfg.backbone_weights)
    blob = {"format": CHECKPOINT_FORMAT, "model": name, "config": asdict(model.cfg),
            "state_dict": {k: v.detach().cpu() for k, v in state.items()}, "meta": meta}
    atomic_torch_save(blob, path)


def load_checkpoint(path: str, expect: str | None = None, device: str = "cpu",
                    env: str | None = None) -> tuple[nn.Module, dict]:
    """Rebuild a slot model from a checkpoint written by save_checkpoint. Returns (model in eval mode, meta).
    With env given, the checkpoint must have been pretrained on that env's frames as they look now (envs.SCENES)."""
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises several types for truncated / foreign files
        raise ValueError(f"could not read slot checkpoint {path!r} ({type(e).__name__}: {e}); "
                         "re-run `python minizero/pretrain_slots.py pretrain` to write a fresh one") from e
    if not isinstance(blob, dict) or blob.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path!r} is not a minizero slots checkpoint (expected format {CHECKPOINT_FORMAT!r}); "
                         "pass a file written by `python minizero/pretrain_slots.py pretrain`")
    if expect is not None and blob["model"] != expect:
        raise ValueError(f"{path!r} holds a {blob['model']!r} model but {expect!r} was expected")
    meta = blob.get("meta", {})
    if env is not None:
        from minizero.envs import SCENES
        if meta.get("env", env) != env:
            raise ValueError(f"{path!r} was pretrained on {meta['env']} frames, not {env}: pass a slots checkpoint of "
                             f"{env} (--slots-checkpoint), or pretrain one: python minizero/pretrain_slots.py pretrain --env {env}")
        if meta.get("scene", "") != SCENES.get(env, ""):
            raise ValueError(f"{path!r} was pretrained on frames of an earlier {env} scene "
                             f"({meta.get('scene') or 'before ' + SCENES[env]}), so its slots do not describe this "
                             f"one: pass one of the current scene (--slots-checkpoint), or pretrain one with python "
                             f"minizero/pretrain_slots.py pretrain --env {env}")
    cls, cfg_cls = MODELS[blob["model"]]
    cfg = cfg_cls(**blob["config"])
    if "backbone_sha256" in meta:  # DINOSAUR on a ViT whose weights file the checkpoint names
        where = cfg.backbone_weights
        if not os.path.isfile(where) or file_sha256(where) != meta["backbone_sha256"]:
            raise ValueError(f"{path!r} was pretrained on the ViT weights {where!r} (sha256 "
                             f"{meta['backbone_sha256'][:12]}...), which are {'changed' if os.path.isfile(where) else 'not there'}: "
                             "put that file back at that path")
    model = cls(cfg)
    missing, unexpected = model.load_state_dict(blob["state_dict"], strict="backbone_sha256" not in meta)
    if unexpected or any(not k.startswith("backbone.") for k in missing):
        raise ValueError(f"{path!r} does not fit a {blob['model']} model of its own config: missing {missing[:4]}, "
                         f"unexpected {unexpected[:4]}")
    return model.to(pick_device(device)).eval(), meta


class SlotsExtractor:
    """Frozen, batched slot extractor: reset() at episode start, then step(obs) each env step.

    Where Slot Attention starts at step t+1: from the slots of step t (pre-initialisation, the paper's §4.1), which
    keeps each object in its slot when the model samples its starting slots; a model with learned starting slots
    (slot_init="learned") starts every step from those instead, since each learned slot binds the same kind of
    object in every frame by itself (`pretrain_slots.py evaluate` measures both as consistency_preinit / _fresh).
    preinit=True or False overrides that rule."""

    def __init__(self, model: nn.Module, device: str = "auto", preinit: bool | None = None):
        self.device = pick_device(device)
        self.preinit = model.cfg.slot_init != "learned" if preinit is None else preinit
        self.model = model.to(self.device).eval().requires_grad_(False)
        self.num_slots, self.slot_dim = model.cfg.num_slots, model.cfg.slot_dim
        self.image_size = model.cfg.image_size
        self.slots: torch.Tensor | None = None                                 # [B, K, D] from the previous step

    @classmethod
    def from_checkpoint(cls, path: str, device: str = "auto", env: str | None = None) -> "SlotsExtractor":
        """The frozen extractor of a checkpoint (checked against env's current frames when env is given)."""
        return cls(load_checkpoint(path, env=env)[0], device)

    def reset(self, indices=None) -> None:
        """Start fresh slots next step: for all entries (None) or only the given batch indices, each in 0..B-1 for
        the batch of B the last step encoded."""
        if indices is None:
            self.slots = None
            return
        idx = torch.as_tensor(indices, dtype=torch.long).flatten()             # checked on the CPU: no device sync
        B = None if self.slots is None else self.slots.shape[0]
        if len(idx) and (idx.min() < 0 or (B is not None and idx.max() >= B)):
            raise ValueError(f"reset indices {idx.tolist()} are not batch entries "
                             f"{'0..' + str(B - 1) if B is not None else '(>= 0)'}; pass each env's index "
                             f"in the batch step() encodes, or reset() for all")
        if self.slots is None or not self.preinit:                             # every step starts fresh anyway
            return
        idx = idx.to(self.device)
        if len(idx):
            self.slots = self.slots.clone()                                    # never mutate slots handed out
            self.slots[idx] = self.model.slot_attention.init_slots(len(idx))

    @torch.no_grad()
    def step(self, obs, return_masks: bool = False):
        """obs uint8 [B, H, W, 3] -> slots [B, K, D] (and masks [B, K, H, W] summing to 1 over K)."""
        image = to_image(obs).to(self.device)
        B, _, H, W = image.shape
        if H != self.image_size or W != self.image_size:
            raise ValueError(f"observations are {H}x{W} but the slot model was trained on "
                             f"{self.image_size}x{self.image_size}; make the env with size={self.image_size}")
        if self.slots is not None and self.slots.shape[0] != B:
            raise ValueError(f"batch size changed from {self.slots.shape[0]} to {B}; call reset() first")
        self.slots, masks = self.model.encode(image, self.slots if self.preinit else None)
        if not return_masks:
            return self.slots
        return self.slots, grid_masks(masks, H)


# ----------------------------------------------------------------------------------------------------------------
# Object discovery metrics: FG-ARI, mBO, slot-order consistency
# ----------------------------------------------------------------------------------------------------------------
def fg_ari(true: torch.Tensor, pred: torch.Tensor) -> torch.Tensor:
    """Adjusted Rand index over foreground pixels (true > 0). true int [B, H, W]; pred labels int [B, H, W]
    or soft masks [B, K, H, W] (argmax). Returns [B] float64; NaN for images with < 2 foreground pixels."""
    true = torch.as_tensor(true).long()
    pred = torch.as_tensor(pred)
    pred = pred.argmax(1) if pred.ndim == 4 else pred.long()
    B = true.shape[0]
    fg = (true > 0).reshape(B, -1, 1).double()
    t = F.one_hot(true.reshape(B, -1), int(true.max()) + 1).double() * fg   # [B, P, C]
    p = F.one_hot(pred.reshape(B, -1), int(pred.max()) + 1).double()         # [B, P, K]
    n_ij = torch.einsum("bpc,bpk->bck", t, p)
    comb = lambda x: x * (x - 1) / 2
    a, b, n = n_ij.sum(2), n_ij.sum(1), n_ij.sum((1, 2))
    index, sa, sb = comb(n_ij).sum((1, 2)), comb(a).sum(1), comb(b).sum(1)
    expected = sa * sb / comb(n).clamp(min=1)
    maximum = (sa + sb) / 2
    ari = torch.where(maximum == expected, torch.ones_like(index), (index - expected) / (maximum - expected))
    return torch.where(n < 2, torch.full_like(ari, float("nan")), ari)


def best_overlaps(true: torch.Tensor, pred: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """For every ground-truth object id c >= 1 of every image: the best IoU with any predicted hard mask, and
    whether c is in the image. true [B, H, W] ids; pred [B, K, H, W] soft or [B, H, W] hard -> two [B, C]."""
    true = torch.as_tensor(true).long()
    pred = torch.as_tensor(pred)
    pred = pred.argmax(1) if pred.ndim == 4 else pred.long()
    t = F.one_hot(true.flatten(1), int(true.max()) + 1)[..., 1:].bool()       # [B, P, C]
    p = F.one_hot(pred.flatten(1), int(pred.max()) + 1).bool()                # [B, P, K]
    inter = torch.einsum("bpc,bpk->bck", t.float(), p.float())
    union = t.sum(1).unsqueeze(2) + p.sum(1).unsqueeze(1) - inter
    return (inter / union.clamp(min=1)).amax(2), t.any(1)


def mean_best_overlap(true: torch.Tensor, pred: torch.Tensor) -> float:
    """mBO: for every ground-truth object (id >= 1) the best IoU with any predicted hard mask, averaged."""
    best, present = best_overlaps(true, pred)
    return float(best[present].mean()) if present.any() else float("nan")


def slot_consistency(masks: torch.Tensor, true: torch.Tensor, min_pixels: int = 4) -> tuple[int, int]:
    """Over one episode (masks [T, K, H, W], true [T, H, W]): for each object, the slot holding most of it at each
    step vs. the slot at its first visible step. Returns (steps with the same slot, steps compared)."""
    true = torch.as_tensor(true).long()
    same = total = 0
    for obj in true.unique().tolist():
        if obj == 0:
            continue
        where = true == obj                                                   # [T, H, W]
        visible = where.flatten(1).sum(1) >= min_pixels
        owner = (masks * where.unsqueeze(1)).flatten(2).sum(2).argmax(1)      # [T]
        owner = owner[visible]
        if len(owner) > 1:
            same += int((owner[1:] == owner[0]).sum())
            total += len(owner) - 1
    return same, total
