"""The network interface both agents share (MuZero, EZ-V2): a config, what an inference returns, and
initial / recurrent inference built from four parts each net defines (paper §3.2, Table 1).

    initial_inference(o)      s = represent(o);        v, p = predict(s)
    recurrent_inference(s, a) s' = dynamics(s, a);     r = predict_reward(s');  v, p = predict(s')

ObjectZeroNet (gnn.py) makes these GNNs over frozen slots; MonolithicNet (ezv2.py) makes them CNNs over pixels.
"""

from dataclasses import asdict, dataclass, field

import torch
import torch.nn as nn
import torch.nn.functional as F

from minizero.supports import Support, gaussian_params, reward_support_dmc, support_to_scalar, value_support_dmc

# ----------------------------------------------------------------------------------------------
# Configuration and outputs (shared by both nets)
# ----------------------------------------------------------------------------------------------

@dataclass
class NetConfig:
    """Model sizes. Defaults are the CPU preset; the paper (OZ-fork oc_cw.yaml) uses K=10, D=192, H=512."""

    arch: str = "objectzero"
    """'objectzero' (slot GNNs, the paper) or 'monolithic' (EZ-V2 CNN baseline)"""
    num_actions: int = 0
    """discrete action count A (Shapes2D: 16); leave 0 for a continuous action space"""
    action_dim: int = 0
    """continuous action dimension (actions in [-1, 1]); leave 0 for a discrete action space"""
    value_support: Support = field(default_factory=value_support_dmc)
    """value bins (EZ-V2 DMC: 51 over [h(-299), h(299)])"""
    reward_support: Support = field(default_factory=reward_support_dmc)
    """reward bins (EZ-V2 DMC: 51 over [h(-2), h(2)])"""
    zero_init_heads: bool = True
    """zero the last layer of the reward, policy and value heads (EZ-V2 init_zero)"""
    zero_init_value: bool = True
    """zero the value output also for continuous actions (EZ-V2 does not): the first TD targets bootstrap from an
    untrained value head, which starts at v = 0 instead of wherever random weights put it"""
    zero_init_policy: bool = True
    """zero a continuous policy's output (mu = 0) even with zero_init_heads off, so the first episodes' actions
    spread over [-1, 1]: a random last layer on slots of a large norm saturates tanh(mu) and holds each joint at a
    limit, and an episode that touches nothing teaches nothing"""
    reward_from: str = "next"
    """ObjectZero: 'next' = reward GNN on the predicted next slots (paper, EZ-V2) or 'transition' = reward GNN on
    the current slots with the action on every node and edge (MuZero's g(s, a)), for rewards the next state
    alone does not show: a Shapes2D bump leaves every object where it was"""
    stacked_frames: int = 1
    """ObjectZero: frames n stacked in each slot (oldest first, slot_dim = n x one frame's size) whose older
    n-1 frames the dynamics shifts along instead of predicting: it predicts only the newest frame, and the
    consistency loss reads only that frame. 1 = one frame per slot (the paper)"""
    num_slots: int = 6
    """ObjectZero: slots K per state (paper: 10)"""
    slot_dim: int = 64
    """ObjectZero: slot size D (paper: 192)"""
    hidden: int = 128
    """ObjectZero: GNN hidden width H (paper: 512)"""
    edges: str = "full"
    """ObjectZero: 'full' (paper: all j != i) or 'knn' (each slot's knn_k nearest slots)"""
    knn_k: int = 4
    """ObjectZero: neighbours per slot when edges='knn'"""
    image_size: int = 64
    """Monolithic: observation height = width (a multiple of 16)"""
    in_channels: int = 3
    """Monolithic: observation channels (3 x frames stacked)"""
    channels: int = 32
    """Monolithic: latent channels C (EZ-V2: 64)"""
    reduced_channels: int = 16
    """Monolithic: 1x1-conv channels before the head MLPs (EZ-V2: 16)"""
    head_hidden: int = 32
    """Monolithic: head MLP width (EZ-V2 fc_layers: [32]; continuous policy uses 64)"""
    proj_hidden: int = 256
    """Monolithic: SimSiam projection width (EZ-V2: 1024)"""
    proj_out: int = 256
    """Monolithic: SimSiam projection output (EZ-V2: 1024)"""
    pred_hidden: int = 64
    """Monolithic: SimSiam prediction head width (EZ-V2: 256)"""

    def __post_init__(self):
        if isinstance(self.value_support, dict):  # from a checkpoint's plain dict
            self.value_support = Support(**self.value_support)
        if isinstance(self.reward_support, dict):
            self.reward_support = Support(**self.reward_support)
        if (self.num_actions > 0) == (self.action_dim > 0):
            raise ValueError(f"NetConfig: set exactly one of num_actions (discrete) and action_dim (continuous), "
                             f"got num_actions={self.num_actions}, action_dim={self.action_dim}")
        if self.arch not in ("objectzero", "monolithic"):
            raise ValueError(f"NetConfig.arch must be 'objectzero' or 'monolithic', got {self.arch!r}")
        if self.reward_from not in ("next", "transition"):
            raise ValueError(f"NetConfig.reward_from must be 'next' or 'transition', got {self.reward_from!r}")
        if self.reward_from == "transition" and self.arch != "objectzero":
            raise ValueError("NetConfig.reward_from='transition' is implemented for arch='objectzero' only")
        if self.stacked_frames < 1 or self.slot_dim % self.stacked_frames:
            raise ValueError(f"NetConfig.stacked_frames must be >= 1 and divide slot_dim {self.slot_dim}, "
                             f"got {self.stacked_frames}")
        if self.edges not in ("full", "knn"):
            raise ValueError(f"NetConfig.edges must be 'full' or 'knn', got {self.edges!r}")

    @property
    def zero_init_policy_head(self) -> bool:
        return self.zero_init_heads or (self.continuous and self.zero_init_policy)

    @property
    def continuous(self) -> bool:
        return self.action_dim > 0

    @property
    def action_size(self) -> int:
        """Width of the action vector fed to the dynamics (one-hot size or action_dim)."""
        return self.action_dim if self.continuous else self.num_actions

    def to_dict(self) -> dict:
        return asdict(self)  # plain dict (nested Supports too) for checkpoints

    @classmethod
    def from_dict(cls, saved: dict) -> "NetConfig":
        """The config of a checkpoint's dict. Fields added since take their defaults; fields this version no longer
        has are dropped where they hold the value that builds today's net, and refused otherwise."""
        saved = dict(saved)
        for name in set(saved) & set(REMOVED_FIELDS):
            value = saved.pop(name)
            if value not in (None, REMOVED_FIELDS[name]):
                raise ValueError(f"this net was built with {name}={value!r}, which this version of minizero no "
                                 f"longer builds; load it with the version that trained it")
        return cls(**saved)


# Fields of earlier versions, with the value that builds the same net as today's code.
REMOVED_FIELDS = {"residual_dynamics": False, "head_width": 0}


@dataclass
class NetOutput:
    """What initial_inference / recurrent_inference return."""

    state: torch.Tensor
    """ObjectZero: slots [B, K, D]; Monolithic: latent [B, C, h, w]"""
    value: torch.Tensor
    """[B] scalar value"""
    value_logits: torch.Tensor
    """[B, S_v]"""
    reward: torch.Tensor
    """[B] scalar reward for the transition into `state` (zeros at the root)"""
    reward_logits: torch.Tensor | None
    """[B, S_r]; None at the root (initial_inference predicts no reward)"""
    policy: torch.Tensor | tuple[torch.Tensor, torch.Tensor]
    """discrete: logits [B, A]; continuous: (mu, sigma) each [B, action_dim], pre-tanh Gaussian"""


class ZeroNet(nn.Module):
    """The two-method MuZero interface on top of represent / dynamics / predict / predict_reward."""

    config: NetConfig

    def encode_action(self, action: torch.Tensor) -> torch.Tensor:
        """Discrete int [B] -> one-hot [B, A]; continuous float [B, action_dim] as is."""
        cfg = self.config
        if cfg.continuous:
            if action.dim() != 2 or action.shape[1] != cfg.action_dim or not action.is_floating_point():
                raise ValueError(f"continuous action must be float [B, {cfg.action_dim}], got "
                                 f"{action.dtype} {tuple(action.shape)}")
            return action.float()
        if action.dim() == 2 and action.shape[1] == 1:
            action = action[:, 0]
        if action.dim() != 1 or action.is_floating_point():
            raise ValueError(f"discrete action must be an integer tensor [B], got {action.dtype} {tuple(action.shape)}")
        if action.numel() and (action.min() < 0 or action.max() >= cfg.num_actions):
            raise ValueError(f"discrete action out of range [0, {cfg.num_actions}): "
                             f"min {action.min().item()}, max {action.max().item()}")
        return F.one_hot(action.long(), cfg.num_actions).float()  # [B, A]

    def _policy(self, x: torch.Tensor):
        return gaussian_params(x) if self.config.continuous else x

    def _check_finite(self, state: torch.Tensor, where: str):
        if not torch.isfinite(state).all():
            raise ValueError(f"{where}: state has NaN/inf entries. If these are encoder slots, check the slots "
                             f"extractor and the replay buffer; if they come from the dynamics, training diverged "
                             f"(lower the learning rate or max_grad_norm).")

    def initial_inference(self, x: torch.Tensor) -> NetOutput:
        """Root of the search: encode (ObjectZero: check the slots), then value and policy."""
        state = self.represent(x)
        value_logits, policy = self.predict(state)
        value = support_to_scalar(value_logits, self.config.value_support)
        return NetOutput(state, value, value_logits, torch.zeros_like(value), None, policy)

    def initial_value(self, x: torch.Tensor) -> torch.Tensor:
        """v(s) alone [B], as initial_inference gives it, without the policy head (the TD bootstrap of eq. 3)."""
        return support_to_scalar(self.predict_value(self.represent(x)), self.config.value_support)

    def recurrent_inference(self, state: torch.Tensor, action: torch.Tensor) -> NetOutput:
        """One model step: next state, reward predicted from it (EZ-V2), then its value and policy."""
        next_state = self.dynamics(state, action)
        reward_logits = self.predict_reward(next_state, state, action)
        value_logits, policy = self.predict(next_state)
        return NetOutput(next_state, support_to_scalar(value_logits, self.config.value_support), value_logits,
                         support_to_scalar(reward_logits, self.config.reward_support), reward_logits, policy)
