"""ObjectZero's object-centric world model: dynamics, reward, value and policy GNNs (paper §4.2-4.3).

The state is a set of K slots s = (s^1..s^K), each a D-vector from the frozen slots extractor
(slots.py). Every model is a C-SWM-style graph network (Kipf et al. 2020): an edge MLP on each
ordered pair of slots, summed over the neighbours j != i, then a node MLP.

    dynamics  (eq. 4):  s'^i = node_T(s^i, a, sum_{j != i} edge_T(s^i, s^j, a))
    heads     (eq. 5):  e^i  = node_X(s^i, sum_{j != i} edge_X(s^i, s^j)),  X in {V, P, R}
                        v / p / r = Linear(sum_i ReLU(e^i))

The action enters every node and every edge (OZ-fork: copy_action, edge_actions) and the dynamics
predicts the next slots directly, not a delta (OZ-fork). Summing over slots makes value, policy and
reward invariant, and the dynamics equivariant, to the order of the slots. Value and reward are
categorical over bins uniform in h-space, h(x) = sign(x)(sqrt(|x|+1)-1) + 0.001x (MuZero appendix
F, EZ-V2), trained against two-hot targets. The consistency loss (eq. 1, last term) is the MSE
between predicted and encoded next slots.

MonolithicNet is the EZ-V2 baseline behind the same interface: a CNN encoder trained end to end,
CNN dynamics with the action broadcast as planes, and SimSiam projection heads for its
negative-cosine consistency loss (paper eq. 1, Table 1). `make_net(NetConfig(arch=...))` picks one.

Beyond the paper: `edges="knn"` keeps only each slot's k nearest slots as neighbours, so an
edge MLP costs O(K k) instead of O(K^2) (benchmarks/bench_gnn.py measures both).

Run the tests: `pytest tests/test_gnn.py`; the cost scaling: `python benchmarks/bench_gnn.py`.
"""

import math
from dataclasses import asdict, dataclass, field

import torch
import torch.nn as nn
import torch.nn.functional as F


# ----------------------------------------------------------------------------------------------
# Categorical supports: h-transform and two-hot targets (MuZero appendix F, EZ-V2)
# ----------------------------------------------------------------------------------------------

H_EPS = 0.001  # the 0.001x term of h (MuZero, EZ-V2)


def h_transform(x: torch.Tensor) -> torch.Tensor:
    """h(x) = sign(x)(sqrt(|x| + 1) - 1) + 0.001 x: squashes large returns so bins stay useful."""
    return torch.sign(x) * (torch.sqrt(torch.abs(x) + 1) - 1) + H_EPS * x


def h_inverse(y: torch.Tensor) -> torch.Tensor:
    """Exact inverse of h (MuZero, Pohlen et al. 2018), computed in float64 for accuracy."""
    y64 = y.double()  # (sqrt(..) - 1) / 0.002 loses ~4 digits in float32
    root = (torch.sqrt(1 + 4 * H_EPS * (torch.abs(y64) + 1 + H_EPS)) - 1) / (2 * H_EPS)
    return (torch.sign(y64) * (root**2 - 1)).to(y.dtype)


@dataclass
class Support:
    """Bins uniform in h-space between h(min) and h(max) (EZ-V2 DMC: 51 bins)."""

    min: float = -299.0
    """smallest representable scalar (before h)"""
    max: float = 299.0
    """largest representable scalar (before h)"""
    num_bins: int = 51
    """number of categories S"""

    def bins(self, device=None) -> torch.Tensor:
        """Bin centres in h-space, [S]."""
        lo, hi = h_transform(torch.tensor([self.min, self.max], dtype=torch.float64)).tolist()
        return torch.linspace(lo, hi, self.num_bins, device=device)


def value_support_dmc() -> Support:
    return Support(-299.0, 299.0, 51)  # EZ-V2 dmc_image.yaml / OZ-fork oc_cw.yaml value_support


def reward_support_dmc() -> Support:
    return Support(-2.0, 2.0, 51)  # EZ-V2 dmc_image.yaml / OZ-fork oc_cw.yaml reward_support


def scalar_to_support(x: torch.Tensor, support: Support) -> torch.Tensor:
    """Two-hot target: h(x) split between its two neighbouring bins; [...] -> [..., S].

    Values outside [min, max] are clipped to the end bins.
    """
    bins = support.bins(x.device)
    lo = bins[0]
    pos = (h_transform(x.float()) - lo) / (bins[1] - bins[0])  # fractional bin index
    pos = pos.clamp(0, support.num_bins - 1)  # clamp after dividing: rounding may overshoot the last bin
    low = pos.floor().clamp(max=support.num_bins - 2)
    frac = (pos - low).unsqueeze(-1)  # [..., 1]
    low = low.long().unsqueeze(-1)
    target = torch.zeros(*x.shape, support.num_bins, device=x.device)
    target.scatter_(-1, low, 1 - frac)
    target.scatter_(-1, low + 1, frac)  # scatter_ (not add) is fine: low and low+1 differ
    return target


def support_to_scalar(logits: torch.Tensor, support: Support) -> torch.Tensor:
    """Expected value in h-space, mapped back with h^-1; logits [..., S] -> [...]."""
    probs = torch.softmax(logits, dim=-1)
    return h_inverse((probs * support.bins(logits.device)).sum(-1))


# ----------------------------------------------------------------------------------------------
# Continuous policy: tanh-squashed Gaussian (EZ-V2 squashed_gaussian, DreamerV3 sigma)
# ----------------------------------------------------------------------------------------------

def gaussian_params(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Head output [B, 2A] -> (mu, sigma) [B, A]: mu = 5 tanh(x/5), sigma = softplus(x + 1) + 0.1."""
    mu_raw, sigma_raw = x.chunk(2, dim=-1)
    return 5 * torch.tanh(mu_raw / 5), F.softplus(sigma_raw + 1.0) + 0.1  # EZ-V2 init_std 1, min_std 0.1


def _log_prob_pre_tanh(u, mu, sigma):
    """log density of a = tanh(u) for u ~ N(mu, sigma), summed over the last dim."""
    log_normal = -0.5 * ((u - mu) / sigma) ** 2 - torch.log(sigma) - 0.5 * math.log(2 * math.pi)
    log_det = 2 * (math.log(2) - u - F.softplus(-2 * u))  # log(1 - tanh(u)^2), stable for large |u|
    return (log_normal - log_det).sum(-1)


def squashed_normal_log_prob(mu, sigma, action, eps=1e-6):
    """log pi(a) of an action in (-1, 1)^A; mu, sigma broadcast against action [..., A] -> [...]."""
    u = torch.atanh(action.clamp(-1 + eps, 1 - eps))  # actions exactly at +-1 would be infinite
    return _log_prob_pre_tanh(u, mu, sigma)


def squashed_normal_sample(mu, sigma, num_samples: int, generator=None) -> torch.Tensor:
    """Reparameterised samples a = tanh(mu + sigma * noise): mu, sigma [B, A] -> [B, N, A]."""
    noise = torch.randn(mu.shape[0], num_samples, mu.shape[1], device=mu.device, dtype=mu.dtype, generator=generator)
    return torch.tanh(mu[:, None] + sigma[:, None] * noise)


def squashed_normal_entropy(mu, sigma, num_samples: int = 16, generator=None) -> torch.Tensor:
    """Monte-Carlo entropy -E[log pi(a)] [B] (no closed form once tanh is applied); differentiable."""
    noise = torch.randn(mu.shape[0], num_samples, mu.shape[1], device=mu.device, generator=generator)
    u = mu[:, None] + sigma[:, None] * noise  # [B, N, A]
    return -_log_prob_pre_tanh(u, mu[:, None], sigma[:, None]).mean(1)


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
    """zero the value output also for continuous actions (EZ-V2 does not; with returns <= 1 an untrained
    value head started at v = 20.8 on an ObjectReaching observation, and early TD targets inherit it)"""
    zero_init_policy: bool = True
    """zero a continuous policy's output (mu = 0) even with zero_init_heads off, so the first episodes' actions
    spread over [-1, 1]: a random last layer on slots of a large norm saturates tanh(mu) and holds each joint at a
    limit, and an episode that touches nothing teaches nothing"""
    reward_from: str = "next"
    """ObjectZero: 'next' = reward GNN on the predicted next slots (paper, EZ-V2) or 'transition' = reward GNN on
    the current slots with the action on every node and edge (MuZero's g(s, a)), for rewards the next state
    alone does not show: a Shapes2D bump leaves every object where it was"""
    residual_dynamics: bool = False
    """ObjectZero: predict the change of every slot, s^ = s + node_T(...) (C-SWM's transition), instead of the
    next slots directly (paper eq. 4, OZ-fork): objects the action does not touch then stay put exactly"""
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
    head_width: int = 0
    """ObjectZero: node output width of the reward / value / policy head GNNs, the layer that is ReLU'd and summed
    over slots; 0 = slot_dim (OZ-fork, D = 192)"""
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


class _ZeroNet(nn.Module):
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


# ----------------------------------------------------------------------------------------------
# Message passing (paper eq. 4-5; C-SWM; OZ-fork layer.py)
# ----------------------------------------------------------------------------------------------

def mlp(in_dim: int, hidden: int, out_dim: int) -> nn.Sequential:
    """C-SWM's 3-layer MLP: Lin, ReLU, Lin, LayerNorm, ReLU, Lin."""
    return nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden),
                         nn.LayerNorm(hidden), nn.ReLU(), nn.Linear(hidden, out_dim))


def neighbours(slots: torch.Tensor, edges: str = "full", k: int = 4) -> torch.Tensor:
    """Indices of the slots that send messages to each slot: [B, K, E], never i itself.

    'full': all K-1 others (E = K-1). 'knn': the min(k, K-1) nearest in slot space (Euclidean).
    """
    B, K, _ = slots.shape
    if edges == "full":
        others = torch.arange(K, device=slots.device).expand(K, K)
        others = others[~torch.eye(K, dtype=torch.bool, device=slots.device)].view(K, K - 1)  # [K, K-1]
        return others.expand(B, K, K - 1)
    dist = torch.cdist(slots.detach(), slots.detach())  # [B, K, K]; the choice of edges is not trained
    dist = dist.masked_fill(torch.eye(K, dtype=torch.bool, device=slots.device), float("inf"))
    return dist.topk(min(k, K - 1), dim=-1, largest=False).indices  # [B, K, E]


class GNN(nn.Module):
    """One round of message passing on the slot graph; optionally conditioned on a global action."""

    def __init__(self, slot_dim: int, hidden: int, out_dim: int, action_dim: int = 0,
                 edges: str = "full", knn_k: int = 4):
        super().__init__()
        self.slot_dim, self.action_dim, self.edges, self.knn_k = slot_dim, action_dim, edges, knn_k
        self.edge_mlp = mlp(2 * slot_dim + action_dim, hidden, hidden)       # edge(s_i, s_j, a)
        self.node_mlp = mlp(slot_dim + action_dim + hidden, hidden, out_dim)  # node(s_i, a, message_i)

    def forward(self, slots: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        """slots [B, K, D], action [B, A] or None -> node outputs [B, K, out_dim]."""
        B, K, D = slots.shape
        nbr = neighbours(slots, self.edges, self.knn_k)  # [B, K, E]
        # The edge MLP's first layer on concat(s_i, s_j, a) equals W_i s_i + W_j s_j + W_a a: apply
        # it per slot (O(K)) and gather per edge, instead of concatenating O(K^2) inputs. Same function
        # (tests/test_gnn.py checks it against eq. 4 written with loops), about half the edge FLOPs.
        first = self.edge_mlp[0]
        w_i, w_j, w_a = first.weight.split([D, D, self.action_dim], dim=1)
        pre_i = slots @ w_i.T + first.bias  # [B, K, H]
        pre_j = slots @ w_j.T               # [B, K, H]
        if action is not None:
            pre_i = pre_i + (action @ w_a.T)[:, None]  # the action reaches every edge (edge_actions)
        pre_j = pre_j[torch.arange(B, device=slots.device)[:, None, None], nbr]  # [B, K, E, H]
        hidden = self.edge_mlp[1:-1](pre_i[:, :, None] + pre_j)                  # [B, K, E, H]
        # The last Linear commutes with the sum over j: sum_j (W h_j + b) = W sum_j h_j + E b.
        last = self.edge_mlp[-1]
        messages = hidden.sum(dim=2) @ last.weight.T + nbr.shape[-1] * last.bias  # [B, K, H]; K=1: zeros
        node_in = [slots] + ([action[:, None].expand(B, K, -1)] if action is not None else []) + [messages]
        return self.node_mlp(torch.cat(node_in, dim=-1))  # [B, K, out_dim]


class GNNHead(nn.Module):
    """Invariant head (eq. 5, OZ-fork OCSupportNetwork): GNN, ReLU, sum over slots, Linear."""

    def __init__(self, slot_dim, hidden, out_dim, edges="full", knn_k=4, zero_init=True, action_dim=0, width=0):
        super().__init__()
        width = width or slot_dim  # node out = D (OZ-fork) unless set
        self.gnn = GNN(slot_dim, hidden, width, action_dim, edges=edges, knn_k=knn_k)
        self.out = nn.Linear(width, out_dim)  # the paper's "MLP" is one Linear in OZ-fork
        if zero_init:
            nn.init.zeros_(self.out.weight)
            nn.init.zeros_(self.out.bias)

    def forward(self, slots, action=None):  # [B, K, D] (and [B, A]) -> [B, out_dim]
        return self.out(F.relu(self.gnn(slots, action)).sum(dim=1))


class ObjectZeroNet(_ZeroNet):
    """ObjectZero (Table 1): GNN dynamics on slots; GNN reward, value and policy heads."""

    def __init__(self, config: NetConfig):
        super().__init__()
        self.config = c = config
        kw = dict(edges=c.edges, knn_k=c.knn_k)
        self.frame_dim = c.slot_dim // c.stacked_frames  # what the dynamics predicts per slot
        self.dynamics_gnn = GNN(c.slot_dim, c.hidden, self.frame_dim, action_dim=c.action_size, **kw)
        kw["width"] = c.head_width
        self.reward_head = GNNHead(c.slot_dim, c.hidden, c.reward_support.num_bins, zero_init=c.zero_init_heads,
                                   action_dim=c.action_size if c.reward_from == "transition" else 0, **kw)
        # EZ-V2 zero-inits the value output only for discrete actions; zero_init_value extends it to continuous
        self.value_head = GNNHead(c.slot_dim, c.hidden, c.value_support.num_bins,
                                  zero_init=c.zero_init_heads and (c.zero_init_value or not c.continuous), **kw)
        policy_out = 2 * c.action_dim if c.continuous else c.num_actions
        self.policy_head = GNNHead(c.slot_dim, c.hidden, policy_out, zero_init=c.zero_init_policy_head, **kw)

    def _check_slots(self, slots: torch.Tensor, where: str):
        K, D = self.config.num_slots, self.config.slot_dim
        if slots.dim() != 3 or tuple(slots.shape[1:]) != (K, D) or not slots.is_floating_point():
            raise ValueError(f"{where}: expected float slots [B, {K}, {D}] (NetConfig num_slots, slot_dim), got "
                             f"{slots.dtype} {tuple(slots.shape)}; do the slots extractor and the config agree?")
        self._check_finite(slots, where)

    def represent(self, slots: torch.Tensor) -> torch.Tensor:
        """The encoder is the frozen slots extractor (slots.py): here we only check its output."""
        self._check_slots(slots, "ObjectZeroNet.represent")
        return slots

    def dynamics(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Eq. 4: next slots [B, K, D], predicted directly (OZ-fork) or as a change (C-SWM), equivariant to slot order.
        With stacked frames the older ones are the state's newer ones, shifted along; only the newest is predicted."""
        self._check_slots(state, "ObjectZeroNet.dynamics")
        d = self.frame_dim
        out = self.dynamics_gnn(state, self.encode_action(action))  # [B, K, d]
        newest = state[..., -d:] + out if self.config.residual_dynamics else out
        if d == state.shape[-1]:  # one frame (the paper): no older frames to shift, no copy in the search's hot path
            return newest
        return torch.cat([state[..., d:], newest], dim=-1)

    def predict(self, state: torch.Tensor):
        """Eq. 5: value logits [B, S_v] and policy (logits [B, A] or (mu, sigma)) of a slot state."""
        return self.value_head(state), self._policy(self.policy_head(state))

    def predict_value(self, state: torch.Tensor) -> torch.Tensor:
        return self.value_head(state)

    def predict_reward(self, next_state: torch.Tensor, state=None, action=None) -> torch.Tensor:
        """Reward logits [B, S_r] of the transition state --action--> next_state: from next_state (EZ-V2) or, with
        reward_from='transition', from (state, action)."""
        if self.config.reward_from == "transition":
            return self.reward_head(state, self.encode_action(action))
        return self.reward_head(next_state)

    def consistency_loss(self, pred_state: torch.Tensor, target_state: torch.Tensor) -> torch.Tensor:
        """Paper §4.2: MSE between predicted and encoded next slots, per sample [B] (mask/weight it); with stacked
        frames, over the newest frame only (the older ones were the targets of earlier steps)."""
        d = self.frame_dim
        return ((pred_state[..., -d:] - target_state[..., -d:].detach()) ** 2).mean(dim=(1, 2))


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


class MonolithicNet(_ZeroNet):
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


def make_net(config: NetConfig | dict) -> ObjectZeroNet | MonolithicNet:
    """One flag switches the agent: NetConfig.arch = 'objectzero' | 'monolithic'."""
    if isinstance(config, dict):
        config = NetConfig(**config)
    return ObjectZeroNet(config) if config.arch == "objectzero" else MonolithicNet(config)
