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
F, EZ-V2; supports.py), trained against two-hot targets. The consistency loss (eq. 1, last term) is the
MSE between predicted and encoded next slots.

The interface (initial / recurrent inference) is zeronet.py's; MonolithicNet, the EZ-V2 baseline behind the
same interface, is ezv2.py's. `make_net(NetConfig(arch=...))` picks one.

Beyond the paper: `edges="knn"` keeps only each slot's k nearest slots as neighbours, so an
edge MLP costs O(K k) instead of O(K^2) (benchmarks/bench_gnn.py measures both).

Run the tests: `pytest tests/test_gnn.py`; the cost scaling: `python benchmarks/bench_gnn.py`.
"""

import torch
import torch.nn as nn
import torch.nn.functional as F

from minizero.ezv2 import MonolithicNet
from minizero.zeronet import NetConfig, ZeroNet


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

    def forward_as_written(self, slots: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        """Eq. 4 as the paper writes it: concat(s_i, s_j, a) -> edge MLP -> sum over j -> node MLP."""
        B, K, D = slots.shape
        nbr = neighbours(slots, self.edges, self.knn_k)                               # [B, K, E]
        s_i = slots[:, :, None].expand(B, K, nbr.shape[-1], D)                        # [B, K, E, D]
        s_j = slots[torch.arange(B, device=slots.device)[:, None, None], nbr]         # [B, K, E, D]
        a = [] if action is None else [action[:, None, None].expand(B, K, nbr.shape[-1], -1)]
        messages = self.edge_mlp(torch.cat([s_i, s_j, *a], dim=-1)).sum(dim=2)       # [B, K, H]
        a = [] if action is None else [action[:, None].expand(B, K, -1)]
        return self.node_mlp(torch.cat([slots, *a, messages], dim=-1))                # [B, K, out_dim]

    def forward(self, slots: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        """slots [B, K, D], action [B, A] or None -> node outputs [B, K, out_dim]: forward_as_written, faster.

        The edge MLP's first layer on concat(s_i, s_j, a) equals W_i s_i + W_j s_j + W_a a, so it runs once per
        slot and is gathered per edge; its last layer commutes with the sum over j, so it runs once per slot too.
        At K = 10, H = 128 this is 1.4-2.0x faster forward + backward on CPU (benchmarks/RESULTS.md)."""
        B, K, D = slots.shape
        nbr = neighbours(slots, self.edges, self.knn_k)  # [B, K, E]
        first = self.edge_mlp[0]
        w_i, w_j, w_a = first.weight.split([D, D, self.action_dim], dim=1)
        pre_i = slots @ w_i.T + first.bias  # [B, K, H]
        pre_j = slots @ w_j.T               # [B, K, H]
        if action is not None:
            pre_i = pre_i + (action @ w_a.T)[:, None]  # the action reaches every edge (edge_actions)
        pre_j = pre_j[torch.arange(B, device=slots.device)[:, None, None], nbr]  # [B, K, E, H]
        hidden = self.edge_mlp[1:-1](pre_i[:, :, None] + pre_j)                  # [B, K, E, H]
        last = self.edge_mlp[-1]  # sum_j (W h_j + b) = W sum_j h_j + E b
        messages = hidden.sum(dim=2) @ last.weight.T + nbr.shape[-1] * last.bias  # [B, K, H]; K=1: zeros
        node_in = [slots] + ([action[:, None].expand(B, K, -1)] if action is not None else []) + [messages]
        return self.node_mlp(torch.cat(node_in, dim=-1))  # [B, K, out_dim]


class GNNHead(nn.Module):
    """Invariant head (eq. 5, OZ-fork OCSupportNetwork): GNN, ReLU, sum over slots, Linear."""

    def __init__(self, slot_dim, hidden, out_dim, edges="full", knn_k=4, zero_init=True, action_dim=0):
        super().__init__()
        self.gnn = GNN(slot_dim, hidden, slot_dim, action_dim, edges=edges, knn_k=knn_k)  # node out = D (OZ-fork)
        self.out = nn.Linear(slot_dim, out_dim)  # the paper's "MLP" is one Linear in OZ-fork
        if zero_init:
            nn.init.zeros_(self.out.weight)
            nn.init.zeros_(self.out.bias)

    def forward(self, slots, action=None):  # [B, K, D] (and [B, A]) -> [B, out_dim]
        return self.out(F.relu(self.gnn(slots, action)).sum(dim=1))


class ObjectZeroNet(ZeroNet):
    """ObjectZero (Table 1): GNN dynamics on slots; GNN reward, value and policy heads."""

    def __init__(self, config: NetConfig):
        super().__init__()
        self.config = c = config
        kw = dict(edges=c.edges, knn_k=c.knn_k)
        self.frame_dim = c.slot_dim // c.stacked_frames  # what the dynamics predicts per slot
        self.dynamics_gnn = GNN(c.slot_dim, c.hidden, self.frame_dim, action_dim=c.action_size, **kw)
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
        """Eq. 4: next slots [B, K, D], predicted directly (OZ-fork), equivariant to slot order.
        With stacked frames the older ones are the state's newer ones, shifted along; only the newest is predicted."""
        self._check_slots(state, "ObjectZeroNet.dynamics")
        d = self.frame_dim
        newest = self.dynamics_gnn(state, self.encode_action(action))  # [B, K, d]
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


def make_net(config: NetConfig | dict) -> ObjectZeroNet | MonolithicNet:
    """One flag switches the agent: NetConfig.arch = 'objectzero' | 'monolithic'."""
    if isinstance(config, dict):
        config = NetConfig.from_dict(config)
    return ObjectZeroNet(config) if config.arch == "objectzero" else MonolithicNet(config)
