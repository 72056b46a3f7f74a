"""What the PPO baselines (baselines.py) read, and how they pool it into features (paper §6).

OCRL steps envs whose observation is the frozen slots of each image (SlotsObservation, carried through an episode
as ObjectZero's extractor is) or the simulator's object slots (OracleSlotsObservation). OC-SA and OC-CA step the
pixels, and OnlineSlots makes their slots inside the policy, trained with it. SlotTransformer is the features
extractor of all three: a Transformer over [CLS; slots] read at the CLS token (OCRL, OC-SA) or one learned query's
cross-attention over the slots (OC-CA), then OCRL's shared MLP.

Tests: `pytest tests/test_baselines.py`.
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn

from minizero.selfplay import oracle_slots
from minizero.slots import SlotAttention

try:
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
except ImportError as e:  # optional dependency: only the baselines need it
    raise ImportError("the PPO baselines need stable-baselines3: pip install -r requirements-baselines.txt") from e


# ----------------------------------------------------------------------------------------------
# Observations: the env's pixels -> the frozen extractor's slots, carried through an episode.
# ----------------------------------------------------------------------------------------------
class SlotsObservation(gym.Wrapper):
    """An env whose observation is the frozen slots float32 [K, D] of its image (one extractor per env)."""

    def __init__(self, env: gym.Env, model: nn.Module, device: str):
        from minizero.slots import SlotsExtractor

        super().__init__(env)
        self.extractor = SlotsExtractor(model, device)  # shares the frozen model, keeps its own slots
        K, D = self.extractor.num_slots, self.extractor.slot_dim
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (K, D), np.float32)

    def encode(self, obs: np.ndarray, info: dict) -> np.ndarray:  # uint8 [H, W, 3] -> float32 [K, D]
        return self.extractor.step(obs[None])[0].cpu().numpy().astype(np.float32)

    def start_episode(self):
        self.extractor.reset()  # fresh slots at episode start

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.start_episode()
        return self.encode(obs, info), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self.encode(obs, info), reward, terminated, truncated, info


class OracleSlotsObservation(SlotsObservation):
    """An env whose observation is its ground-truth object slots float32 [N, 11] (selfplay.oracle_slots)."""

    def __init__(self, env: gym.Env, num_objects: int):
        gym.Wrapper.__init__(self, env)
        self.num_objects = num_objects
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (num_objects, 11), np.float32)

    def encode(self, obs: np.ndarray, info: dict) -> np.ndarray:
        return oracle_slots(obs[None], info["segmentation"][None], self.num_objects)[0].numpy()

    def start_episode(self):
        pass  # ground truth carries nothing from step to step


# ----------------------------------------------------------------------------------------------
# Slots trained online (OC-SA, OC-CA) and the pooling of all three: Transformer / cross-attention over the slots.
# ----------------------------------------------------------------------------------------------
class OnlineSlots(nn.Module):
    """OC-SA / OC-CA's slots, trained with the policy: [B, 3, H, W] in [0, 1] -> [B, K, D]. A small CNN (two 5x5
    stride-2 convs, one 3x3) with Slot Attention's soft position embedding, LayerNorm and MLP, then Slot Attention
    (slots.py) from K learned starting slots."""

    def __init__(self, image_size: int, num_slots: int, slot_dim: int):
        super().__init__()
        d = slot_dim
        self.cnn = nn.Sequential(nn.Conv2d(3, d, 5, 2, 2), nn.ReLU(), nn.Conv2d(d, d, 5, 2, 2), nn.ReLU(),
                                 nn.Conv2d(d, d, 3, 1, 1))
        side = torch.linspace(0, 1, -(-image_size // 4))
        y, x = torch.meshgrid(side, side, indexing="ij")
        self.register_buffer("grid", torch.stack([y, x, 1 - y, 1 - x], -1).reshape(1, -1, 4), persistent=False)
        self.position = nn.Linear(4, d)
        self.mlp = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, d), nn.ReLU(), nn.Linear(d, d))
        self.slot_attention = SlotAttention(d, num_slots, d, 2 * d, iters=3, init="learned")

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        features = self.cnn(image).flatten(2).transpose(1, 2) + self.position(self.grid)   # [B, N, D]
        return self.slot_attention(self.mlp(features))[0]


class SlotTransformer(BaseFeaturesExtractor):
    """[B, K, D] slots -> [B, 64] features: Linear, then pool = 'cls' (prepend CLS, Transformer encoder, CLS output:
    OCRL, OC-SA) or 'query' (one learned query's multi-head cross-attention over the slots: OC-CA), shared MLP.
    With `online` ({num_slots, slot_dim}) the observations are images and OnlineSlots makes the slots."""

    def __init__(self, observation_space: gym.spaces.Box, d_model: int = 128, nhead: int = 8, num_layers: int = 1,
                 dim_feedforward: int = 2048, dropout: float = 0.1, mlp: int = 64, pool: str = "cls",
                 online: dict | None = None):
        super().__init__(observation_space, features_dim=mlp)
        self.online = None if online is None else OnlineSlots(observation_space.shape[-1], **online)
        slot_dim = observation_space.shape[-1] if online is None else online["slot_dim"]
        self.embed = nn.Linear(slot_dim, d_model)
        self.pool = pool
        self.cls = nn.Parameter(torch.zeros(1, 1, d_model))  # OCRL: zeros, no positional encoding (slots are a set)
        if pool == "cls":
            layer = nn.TransformerEncoderLayer(d_model, nhead, dim_feedforward, dropout, batch_first=True)  # post-LN
            self.encoder = nn.TransformerEncoder(layer, num_layers, enable_nested_tensor=False)
        else:  # the query starts at zeros as OCRL's CLS does; learned
            self.attend = nn.MultiheadAttention(d_model, nhead, dropout=dropout, batch_first=True)
        # OCRL's sb3_acnet/mlp.yaml shares two ReLU layers between policy and value; SB3 >= 1.8 has no shared
        # net_arch, so they sit here (the same network: the extractor is shared by both heads).
        self.shared = nn.Sequential(nn.Linear(d_model, mlp), nn.ReLU(), nn.Linear(mlp, mlp), nn.ReLU())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = self.embed(obs if self.online is None else self.online(obs))  # [B, K, d]
        cls = self.cls.expand(len(x), -1, -1)
        if self.pool == "query":
            return self.shared(self.attend(cls, x, x, need_weights=False)[0][:, 0])  # [B, 64]
        return self.shared(self.encoder(torch.cat([cls, x], dim=1))[:, 0])  # CLS of [B, K+1, d] -> [B, 64]
