"""The EZ-V2 baseline (paper Table 1 top; EZ-V2 base_model.py): a monolithic net over pixels, trained end to end.

A CNN encoder (EZ-V2's DownSample) turns a 64x64 image into a C x 4 x 4 latent; the dynamics concatenates the
action, broadcast as planes and embedded, and applies a residual block; value, policy and reward heads reduce the
latent with a 1x1 conv and an MLP. Its consistency loss (eq. 1's L_G) is SimSiam's negative cosine between the
projected prediction of the next latent and the stop-gradient projection of the encoded next frame.

Run the tests: `pytest tests/test_gnn.py -k monolithic`.
"""

import torch
import torch.nn as nn
import torch.nn.functional as F

from minizero.zeronet import NetConfig, ZeroNet

# ----------------------------------------------------------------------------------------------
# Monolithic EZ-V2 baseline (paper Table 1 top; EZ-V2 base_model.py)
# ----------------------------------------------------------------------------------------------

def conv3x3(c_in, c_out, stride=1):
    return nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False)


class ResidualBlock(nn.Module):
    """Post-activated residual block (EZ-V2); optional stride-2 downsampling of the shortcut."""

    def __init__(self, c_in, c_out, stride=1):
        super().__init__()
        self.conv1, self.bn1 = conv3x3(c_in, c_out, stride), nn.BatchNorm2d(c_out)
        self.conv2, self.bn2 = conv3x3(c_out, c_out), nn.BatchNorm2d(c_out)
        self.shortcut = conv3x3(c_in, c_out, stride) if (stride != 1 or c_in != c_out) else nn.Identity()

    def forward(self, x):
        out = F.relu(self.bn1(self.conv1(x)))
        return F.relu(self.bn2(self.conv2(out)) + self.shortcut(x))


def bn_mlp(in_dim, hidden, out_dim, zero_init=False):
    """EZ-V2's head MLP: Lin, BN, ELU, Lin."""
    net = nn.Sequential(nn.Linear(in_dim, hidden), nn.BatchNorm1d(hidden), nn.ELU(), nn.Linear(hidden, out_dim))
    if zero_init:
        nn.init.zeros_(net[-1].weight)
        nn.init.zeros_(net[-1].bias)
    return net


def negative_cosine(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """-cos(a, b) per row [B]: -1 for parallel vectors, +1 for opposite ones (SimSiam, EZ-V2)."""
    return -(F.normalize(a, dim=-1) * F.normalize(b, dim=-1)).sum(-1)


class MonolithicNet(ZeroNet):
    """EZ-V2 with images (paper's EZ-V2 baseline): CNN encoder, CNN dynamics, conv+MLP heads.

    Uses BatchNorm as EZ-V2 does: call .eval() for acting and reanalysis, .train() for updates.
    """

    def __init__(self, config: NetConfig):
        super().__init__()
        self.config = c = config
        if c.image_size % 16:
            raise ValueError(f"NetConfig.image_size must be a multiple of 16 (four stride-2 stages), got {c.image_size}")
        C, self.hw = c.channels, c.image_size // 16  # 64x64 -> 4x4 latent
        # EZ-V2 DownSample: conv/2, res, res/2, res, pool/2, res, pool/2, then one more res block.
        self.encoder = nn.Sequential(
            conv3x3(c.in_channels, C // 2, 2), nn.BatchNorm2d(C // 2), nn.ReLU(),
            ResidualBlock(C // 2, C // 2), ResidualBlock(C // 2, C, stride=2), ResidualBlock(C, C),
            nn.AvgPool2d(3, 2, 1), ResidualBlock(C, C), nn.AvgPool2d(3, 2, 1), ResidualBlock(C, C))
        # Dynamics: action planes -> 1x1 conv embedding (EZ-V2 action_embedding_dim 16), concat, conv, residual.
        self.action_embed = nn.Sequential(nn.Conv2d(c.action_size, 16, 1), nn.LayerNorm([16, self.hw, self.hw]),
                                          nn.ReLU())
        self.dyn_conv, self.dyn_bn = conv3x3(C + 16, C), nn.BatchNorm2d(C)
        self.dyn_block = ResidualBlock(C, C)
        flat = c.reduced_channels * self.hw * self.hw

        def reduce():  # 1x1 conv to reduced channels, BN, ReLU, flatten (EZ-V2 heads)
            return nn.Sequential(nn.Conv2d(C, c.reduced_channels, 1), nn.BatchNorm2d(c.reduced_channels),
                                 nn.ReLU(), nn.Flatten())

        self.pred_block = ResidualBlock(C, C)
        zero_value = c.zero_init_heads and (c.zero_init_value or not c.continuous)
        self.value_head = nn.Sequential(reduce(), bn_mlp(flat, c.head_hidden, c.value_support.num_bins,
                                                         zero_init=zero_value))
        policy_out, policy_hidden = (2 * c.action_dim, 64) if c.continuous else (c.num_actions, c.head_hidden)
        self.policy_head = nn.Sequential(reduce(), bn_mlp(flat, policy_hidden, policy_out,
                                                          zero_init=c.zero_init_policy_head))
        self.reward_head = nn.Sequential(reduce(), bn_mlp(flat, c.head_hidden, c.reward_support.num_bins,
                                                          zero_init=c.zero_init_heads))
        # SimSiam (EZ-V2 ProjectionNetwork / ProjectionHeadNetwork): only the predicted branch gets the head.
        P = c.proj_out
        self.projection = nn.Sequential(
            nn.Flatten(), nn.Linear(C * self.hw * self.hw, c.proj_hidden), nn.BatchNorm1d(c.proj_hidden), nn.ReLU(),
            nn.Linear(c.proj_hidden, c.proj_hidden), nn.BatchNorm1d(c.proj_hidden), nn.ReLU(),
            nn.Linear(c.proj_hidden, P), nn.BatchNorm1d(P))
        self.prediction = nn.Sequential(nn.Linear(P, c.pred_hidden), nn.BatchNorm1d(c.pred_hidden), nn.ReLU(),
                                        nn.Linear(c.pred_hidden, P))

    def represent(self, obs: torch.Tensor) -> torch.Tensor:
        """uint8 images [B, H, W, C_in] -> latent [B, C, h, w]; trained end to end (unlike slots)."""
        c = self.config
        if obs.dtype != torch.uint8 or obs.dim() != 4 or tuple(obs.shape[1:]) != (c.image_size, c.image_size,
                                                                                   c.in_channels):
            raise ValueError(f"MonolithicNet.represent: expected uint8 images [B, {c.image_size}, {c.image_size}, "
                             f"{c.in_channels}] straight from the env, got {obs.dtype} {tuple(obs.shape)}")
        x = obs.permute(0, 3, 1, 2).float() / 255.0  # [B, C_in, H, W]
        return self.encoder(x)  # [B, C, h, w]

    def dynamics(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Latent [B, C, h, w] and action -> next latent; the action is broadcast as planes (EZ-V2)."""
        self._check_finite(state, "MonolithicNet.dynamics")
        a = self.encode_action(action)[:, :, None, None].expand(-1, -1, self.hw, self.hw)  # [B, A, h, w]
        x = self.dyn_bn(self.dyn_conv(torch.cat([state, self.action_embed(a)], dim=1)))
        return self.dyn_block(F.relu(x + state))  # [B, C, h, w]

    def predict(self, state: torch.Tensor):
        x = self.pred_block(state)
        return self.value_head(x), self._policy(self.policy_head(x))

    def predict_value(self, state: torch.Tensor) -> torch.Tensor:
        return self.value_head(self.pred_block(state))

    def predict_reward(self, next_state: torch.Tensor, state=None, action=None) -> torch.Tensor:
        return self.reward_head(next_state)

    def consistency_loss(self, pred_state: torch.Tensor, target_state: torch.Tensor) -> torch.Tensor:
        """Eq. 1's L_G: -cos(prediction(projection(s_hat)), stop_grad(projection(s))), per sample [B]."""
        pred = self.prediction(self.projection(pred_state))
        target = self.projection(target_state).detach()  # SimSiam stop-gradient branch
        return negative_cosine(pred, target)
