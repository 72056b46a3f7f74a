"""Learning targets of EfficientZeroV2 / ObjectZero (paper §3.2, eq. 2-3).

For a replay sample that starts at buffer row t and is unrolled for k = 0..U steps, the learner
needs, at every unroll step k:

  reward target   u_{t+k-1}                                   (the environment reward, k >= 1)
  policy target   pi_{t+k}                                    (the search's improved policy)
  value target    z_{t+k}, the mixed target of eq. 3:

      z = sum_{i<l} gamma^i u_{t+i} + gamma^l v_target(s_{t+l})   if  step < T1  or  index > |D| - T2
      z = V_S(s_t)   (the search value, eq. 2, from re-running search: reanalysis)   otherwise

The n-step TD target (l = 5) bootstraps from the *lagged target network*, and stops at episode ends:
after a true termination nothing is bootstrapped (the value of an absorbing state is 0); after a
time-limit truncation the last observation is still bootstrapped.

The target rules are pure functions on batched tensors. At the end of the file, `Replay` is the buffer
they read: it lays out each episode as rows o_0 .. o_T, where row T holds the final observation
(no action, no reward) and `episode_end[t] = T` for every row of that episode; train.py samples it
with priorities and gathers the rows.

Run the tests:  python -m pytest tests/test_targets.py -q
"""
from __future__ import annotations

import torch


def unroll_rows(start: torch.Tensor, episode_end: torch.Tensor, num_unroll: int):
    """Rows t+k visited by an unroll and which of them are inside the episode.

    start [B] (non-final rows), episode_end [B] (row of the episode's final observation).
    Returns rows [B, U+1] (clamped to episode_end, so always valid indices) and
    state_mask [B, U+1]: 1 where t+k <= episode_end (a real observation exists).
    """
    k = torch.arange(num_unroll + 1, device=start.device)  # [U+1]
    raw = start[:, None] + k[None, :]  # [B, U+1]
    state_mask = (raw <= episode_end[:, None]).float()
    rows = torch.minimum(raw, episode_end[:, None])
    return rows, state_mask


def n_step_td_target(rewards: torch.Tensor, reward_mask: torch.Tensor, bootstrap_value: torch.Tensor,
                     bootstrap_mask: torch.Tensor, discount: float) -> torch.Tensor:
    """z = sum_{i<h} gamma^i u_i + gamma^h v_boot (eq. 3, first case), for h <= l available rewards.

    rewards, reward_mask [B, l]: the next l rewards and 1 where they exist (inside the episode;
    the mask must be a prefix of ones). bootstrap_value [B]: target-network value at row t+h, where
    h = reward_mask.sum(1). bootstrap_mask [B]: 0 when row t+h is a true terminal state.
    """
    l = rewards.shape[1]
    gammas = discount ** torch.arange(l, dtype=rewards.dtype, device=rewards.device)  # [l]
    h = reward_mask.sum(1)  # [B]
    return (rewards * reward_mask * gammas).sum(1) + discount ** h * bootstrap_value * bootstrap_mask


def td_targets_for_unroll(rows: torch.Tensor, episode_end: torch.Tensor, terminated: torch.Tensor,
                          rewards_table: torch.Tensor, values_table, td_steps: int, discount: float):
    """n-step TD targets for every unroll row at once.

    rows [B, U+1] from `unroll_rows`; episode_end [B]; terminated [B] (1 if the episode ended by
    termination, 0 if by the time limit or still running); rewards_table: a 1-D tensor of all buffer
    rewards (indexable by row); values_table(rows) -> [...]: the target network's value at those rows.
    Returns z [B, U+1].
    """
    offs = torch.arange(td_steps, device=rows.device)  # [l]
    r_rows = rows[:, :, None] + offs  # [B, U+1, l]
    end = episode_end[:, None, None]
    reward_mask = (r_rows < end).float()  # rewards exist only before the final row
    rewards = rewards_table[torch.minimum(r_rows, end)] * reward_mask
    boot_rows = torch.minimum(rows + td_steps, episode_end[:, None])  # [B, U+1]
    at_end = boot_rows == episode_end[:, None]
    bootstrap_mask = 1.0 - (at_end & terminated[:, None].bool()).float()
    bootstrap_value = values_table(boot_rows)  # [B, U+1]
    B, U1 = rows.shape
    z = n_step_td_target(rewards.reshape(B * U1, td_steps), reward_mask.reshape(B * U1, td_steps),
                         bootstrap_value.reshape(-1), bootstrap_mask.reshape(-1), discount)
    return z.reshape(B, U1)


def use_td_mask(train_step: int, sample_index: torch.Tensor, buffer_size: int,
                start_mix_step: int, fresh_threshold: int) -> torch.Tensor:
    """Eq. 3's condition: 1 where the TD target is used (i_t < T1 or i_s > |D| - T2), else 0.

    sample_index [B]: position of the sample in the buffer in insertion order (0 = oldest).
    start_mix_step T1: EZ-V2 `start_use_mix_training_steps` (DMC 4e4).
    fresh_threshold T2: EZ-V2 `mixed_value_threshold` (DMC 2e4).
    """
    if train_step < start_mix_step:
        return torch.ones_like(sample_index, dtype=torch.bool)
    return sample_index > buffer_size - fresh_threshold


def mixed_value_target(td_target: torch.Tensor, search_value: torch.Tensor,
                       use_td: torch.Tensor) -> torch.Tensor:
    """Eq. 3: the TD target where `use_td`, otherwise the reanalysed search value (eq. 2)."""
    if use_td.dim() < td_target.dim():
        use_td = use_td.reshape(use_td.shape + (1,) * (td_target.dim() - use_td.dim()))
    return torch.where(use_td, td_target, search_value)


def priority_weights(priorities: torch.Tensor, indices: torch.Tensor, alpha: float, beta: float,
                     clip: tuple[float, float] = (0.1, 1.0)) -> torch.Tensor:
    """Importance weights of prioritised replay, w = (N P(i))^-beta / max w, clipped to [0.1, 1] (EZ-V2).

    priorities [N] of the whole buffer (already raised to alpha or not; alpha applied here), indices [B].
    """
    p = priorities.clamp_min(1e-6) ** alpha
    prob = p / p.sum()
    w = (len(priorities) * prob[indices]) ** (-beta)
    w = w / w.max()
    return w.clamp(*clip)


# ----------------------------------------------------------------------------------------------
# Replay buffer (plumbing). Each finished episode is appended as rows o_0 .. o_T: row t holds the
# observation (slots for ObjectZero, the image for EZ-V2), the action taken, the reward received,
# the search's policy target and root value; row T holds only the final observation. The encoder
# is frozen, so slots are stored once and reanalysis never re-encodes.
# ----------------------------------------------------------------------------------------------
class Replay:
    def __init__(self, obs_shape, obs_dtype, action_shape, action_dtype, num_targets, cand_shape):
        self.size = 0
        self.specs = {  # name: (shape per row, dtype)
            "obs": (obs_shape, obs_dtype),
            "action": (action_shape, action_dtype),
            "reward": ((), torch.float32),
            "policy": ((num_targets,), torch.float32),  # improved policy over root actions/candidates
            "candidates": (cand_shape, torch.float32),  # continuous: the root candidates [M, act_dim]
            "root_value": ((), torch.float32),
            "episode_end": ((), torch.long),  # row of the episode's final observation
            "terminated": ((), torch.bool),  # the episode ended by termination, not the time limit
            "priority": ((), torch.float32),
        }
        self.data = {k: torch.zeros((1024, *s), dtype=d) for k, (s, d) in self.specs.items()}

    def add_episode(self, ep: dict, terminated: bool):
        """ep: lists per field for T transitions plus the final observation (len(ep['obs']) = T + 1)."""
        T = len(ep["action"])
        n = T + 1
        while self.size + n > len(self.data["obs"]):
            self.data = {k: torch.cat([v, torch.zeros_like(v)]) for k, v in self.data.items()}
        s, rows = self.size, slice(self.size, self.size + n)
        self.data["obs"][rows] = torch.stack(ep["obs"])
        for k in ("action", "reward", "policy", "candidates", "root_value"):
            self.data[k][s:s + T] = torch.stack([torch.as_tensor(x) for x in ep[k]]).to(self.data[k].dtype)
        self.data["episode_end"][rows] = s + T
        self.data["terminated"][rows] = terminated
        top = self.data["priority"][:s].max().item() if s else 1.0
        self.data["priority"][s:s + T] = top  # new data is sampled at the highest priority
        self.data["priority"][s + T] = 0.0  # a final row starts no unroll
        self.size += n

    def sample(self, batch_size: int, alpha: float, beta: float, gen: torch.Generator):
        pr = self.data["priority"][:self.size]
        idx = torch.multinomial(pr.clamp_min(0) ** alpha, batch_size, replacement=True, generator=gen)
        w = priority_weights(pr.clamp_min(1e-6), idx, alpha, beta)
        return idx, w

    def update_priorities(self, idx, prio):
        self.data["priority"][idx] = prio.detach().float().clamp_min(1e-4)

    def state_dict(self):
        return {"size": self.size, **{k: v[:self.size].clone() for k, v in self.data.items()}}

    def load_state_dict(self, sd):
        self.size = int(sd["size"])
        for k, v in self.data.items():
            cap = max(1024, self.size)
            self.data[k] = torch.zeros((cap, *v.shape[1:]), dtype=v.dtype)
            self.data[k][:self.size] = sd[k]
