"""What the nets' heads output (MuZero appendix F, EZ-V2): categorical value and reward over bins in h-space, and the
tanh-squashed Gaussian policy of continuous actions.

Value and reward are categorical over S bins uniform in h-space, h(x) = sign(x)(sqrt(|x|+1)-1) + 0.001x, so that
large returns do not swamp the bins; a scalar target becomes a two-hot vector over its two neighbouring bins, and a
prediction's scalar is h^-1 of the expected bin. A continuous policy is a Gaussian N(mu, sigma) per action dimension
whose samples are squashed by tanh into (-1, 1).

Run the tests: `pytest tests/test_gnn.py -k "support or squashed"`.
"""

import math
from dataclasses import dataclass

import torch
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
