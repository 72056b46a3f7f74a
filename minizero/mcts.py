"""Batched Gumbel search with Sequential Halving, the planner of EfficientZero V2 (paper §3.2).

At the root, Gumbel noise g picks the m actions to consider (the top-m of g + logits) and Sequential
Halving spends the n simulations on them, halving the set each phase. Every simulation walks down the
tree (root: Sequential Halving; interior nodes: argmax_a pi'(a) - N(a) / (1 + sum_b N(b))), calls the
model once for the whole batch, and backs the discounted return up the path. The outputs are

    action         = the most visited considered action, ties broken by g + logits + sigma(q)
    action_weights = pi' = softmax(logits + sigma(completed Q))        (the policy target)
    search_value   = V_S(s_t) = mean of v_hat(s_t) and every return backed up to the root   (SVE, eq. 2)

with completed Q: unvisited children get v_mix = (v_hat + sum_b N_b * sum_visited pi q / sum_visited pi)
/ (1 + sum_b N_b), rescaled to [0, 1] per node, and sigma(q) = (c_visit + max_b N_b) * c_scale * q.
The core follows mctx (gumbel_muzero_policy, seq_halving.py, qtransforms.py); continuous actions follow
EZ-V2: K root candidates sampled from the squashed Gaussian policy (4 from it, 12 with 3x sigma), a
uniform prior over them, and 2 children sampled at each expanded interior node; the search then runs
over candidates exactly as over discrete actions.

The tree is a set of tensors [B, nodes, ...] so B roots (self-play envs, a reanalysis batch) are searched
together; node 0 is the root and simulation s expands node s + 1. Values are single-player (no sign
flips) and returns are discounted with `discount`.

    out = gumbel_search(net.initial_inference(slots), recurrent_fn_from_net(net), num_simulations=32)
    tests: pytest tests/test_mcts.py        speed: python benchmarks/bench_mcts.py
"""
import math
from dataclasses import dataclass

import torch

from minizero.supports import squashed_normal_sample

LOW_LOGIT = -1e9  # stands in for -inf in logits, so softmax and max never meet inf - inf (mctx low_logit)


def softmax(x):
    """Softmax over the last dim. torch.softmax on CPU splits even a tiny [B, A] input over its thread
    pool, and with busy cores each call then waits milliseconds for the threads; this does not."""
    e = torch.exp(x - x.amax(-1, keepdim=True))
    return e / e.sum(-1, keepdim=True)


# ----------------------------------------------------------------------------------------------
# Inputs and outputs
# ----------------------------------------------------------------------------------------------

@dataclass
class Root:
    """The network's view of the B root states. A zeronet.NetOutput from initial_inference fits as is."""

    value: torch.Tensor
    """[B] v_hat of the root"""
    policy: torch.Tensor | tuple[torch.Tensor, torch.Tensor]
    """discrete: logits [B, A]; continuous: (mu, sigma) each [B, action_dim], pre-tanh Gaussian"""
    state: torch.Tensor
    """[B, ...] latent state, batch on dim 0, fed back to recurrent_fn"""


@dataclass
class SearchOutput:
    """Result of gumbel_search for B roots (A = discrete actions, or K = continuous candidates)."""

    action: torch.Tensor
    """[B] long: index of the chosen action (discrete) or candidate (continuous)"""
    action_weights: torch.Tensor
    """[B, A] improved policy pi' = softmax(logits + sigma(completed Q)), the policy target"""
    visit_counts: torch.Tensor
    """[B, A] root visit counts (sum to num_simulations)"""
    search_value: torch.Tensor
    """[B] SVE (eq. 2): mean of v_hat and every return backed up to the root"""
    completed_q: torch.Tensor
    """[B, A] root Q values, unvisited ones completed with v_mix (in value units, not rescaled)"""
    continuous_action: torch.Tensor | None = None
    """continuous only: [B, action_dim] the chosen candidate, to send to the environment"""
    candidates: torch.Tensor | None = None
    """continuous only: [B, K, action_dim] the root candidates action_weights refers to"""


def recurrent_fn_from_net(net):
    """Adapt a network with recurrent_inference(state, action) -> NetOutput to the search's recurrent_fn."""
    def recurrent_fn(state, action):
        out = net.recurrent_inference(state, action)
        return out.reward, out.value, out.policy, out.state
    return recurrent_fn


# ----------------------------------------------------------------------------------------------
# Sequential Halving (mctx seq_halving.py)
# ----------------------------------------------------------------------------------------------

def sequential_halving_schedule(num_simulations: int, num_considered: int) -> list[int]:
    """Visit count the root child picked at each simulation must have (mctx get_sequence_of_considered_visits).

    Each phase visits every one of the k considered actions `extra` times, then halves k (never below 2);
    the phases share the budget so that each gets about n / log2(m) simulations. With m = 1 (or one valid
    action) every simulation goes to the same action. (m=8, n=24) -> [0]*8 + [1]*4 + [2]*4 + [3,3,4,4,5,5,6,6].
    """
    if num_considered <= 1:
        return list(range(num_simulations))
    log2max = math.ceil(math.log2(num_considered))
    sequence, visits, k = [], [0] * num_considered, num_considered
    while len(sequence) < num_simulations:
        extra = max(1, num_simulations // (log2max * k))
        for _ in range(extra):
            sequence.extend(visits[:k])
            visits[:k] = [v + 1 for v in visits[:k]]
        k = max(2, k // 2)
    return sequence[:num_simulations]


def considered_visits_table(num_simulations: int, max_considered: int, device=None) -> torch.Tensor:
    """[m + 1, n] long: row k is the schedule for k considered actions (a root with fewer valid actions
    than m considers them all, so each root reads the row min(m, #valid))."""
    rows = [sequential_halving_schedule(num_simulations, k) for k in range(max_considered + 1)]
    return torch.tensor(rows, dtype=torch.long, device=device)


# ----------------------------------------------------------------------------------------------
# Completed Q and the sigma transform (mctx qtransforms.py, qtransform_completed_by_mix_value)
# ----------------------------------------------------------------------------------------------

def mixed_value(raw_value, q, child_visits, prior):
    """v_mix [B] = (v_hat + sum_b N_b * sum_visited pi q / sum_visited pi) / (1 + sum_b N_b).

    raw_value [B] is the network's v_hat of the node; q, child_visits and the prior pi = softmax(logits)
    are [B, A]. With no visited child it is exactly v_hat.
    """
    probs = prior.clamp(min=torch.finfo(prior.dtype).tiny)  # a visited action of prior 0 still counts
    visited = child_visits > 0
    sum_n = child_visits.sum(-1)
    sum_p = probs.masked_fill(~visited, 0.0).sum(-1)
    weighted_q = (probs * q).masked_fill(~visited, 0.0).sum(-1) / sum_p.clamp(min=torch.finfo(probs.dtype).tiny)
    return (raw_value + sum_n * weighted_q) / (1 + sum_n)


def completed_q(raw_value, q, child_visits, prior):
    """[B, A]: the child's Q where visited, v_mix where not."""
    v_mix = mixed_value(raw_value, q, child_visits, prior)
    return torch.where(child_visits > 0, q, v_mix[:, None])


def sigma_transform(cq, child_visits, valid, c_visit: float = 50.0, c_scale: float = 0.1):
    """sigma(q) = (c_visit + max_b N_b) * c_scale * q01, q01 = completed Q min-max rescaled over the node's
    valid children to [0, 1] (c_visit = 50, c_scale = 0.1: mctx, EZ-V2, OZ-fork oc_cw.yaml). [B, A]."""
    lo = cq.masked_fill(~valid, math.inf).amin(-1, keepdim=True)
    hi = cq.masked_fill(~valid, -math.inf).amax(-1, keepdim=True)
    q01 = (cq - lo) / (hi - lo).clamp(min=1e-8)
    scale = (c_visit + child_visits.amax(-1, keepdim=True)) * c_scale
    return (scale * q01).masked_fill(~valid, 0.0)


# ----------------------------------------------------------------------------------------------
# Action selection: root (Sequential Halving) and interior nodes
# ----------------------------------------------------------------------------------------------

def root_action(gumbel, logits, sigma_q, child_visits, considered_visit, valid):
    """argmax of g + logits + sigma(q) among valid actions whose visit count equals considered_visit [B].

    Unvisited actions all share v_mix, so while considered_visit = 0 this ranks by g + logits: the first
    m simulations visit exactly the top-m, and later phases keep the best of them.
    """
    score = (gumbel + logits + sigma_q).clamp(min=LOW_LOGIT)
    allowed = valid & (child_visits == considered_visit[:, None])
    return score.masked_fill(~allowed, -math.inf).argmax(-1)


def interior_action(logits, sigma_q, child_visits, valid):
    """argmax_a pi'(a) - N(a) / (1 + sum_b N_b), pi' = softmax(logits + sigma(q)): visits follow pi'."""
    pi = softmax((logits + sigma_q).masked_fill(~valid, -math.inf))
    score = pi - child_visits / (1 + child_visits.sum(-1, keepdim=True))
    return score.masked_fill(~valid, -math.inf).argmax(-1)


# ----------------------------------------------------------------------------------------------
# Continuous candidates (EZ-V2 sample_actions)
# ----------------------------------------------------------------------------------------------

def sample_squashed_gaussian(mu, sigma, num: int, generator=None):
    """a = tanh(mu + sigma * eps), clipped to +-0.999 (EZ-V2): mu, sigma [B, dim] -> [B, num, dim]."""
    return squashed_normal_sample(mu, sigma, num, generator).clamp(-0.999, 0.999)


def root_candidates(mu, sigma, num_policy=4, num_wide=12, wide_scale=3.0, evaluation=False, generator=None):
    """[B, K, dim] root candidates: num_policy from the policy and num_wide from it with wide_scale x sigma
    (EZ-V2 policy_action_num 4, random_action_num 12, std_magnification 3); evaluation: all from the policy."""
    if evaluation:
        return sample_squashed_gaussian(mu, sigma, num_policy + num_wide, generator)
    return torch.cat([sample_squashed_gaussian(mu, sigma, num_policy, generator),
                      sample_squashed_gaussian(mu, wide_scale * sigma, num_wide, generator)], 1)


# ----------------------------------------------------------------------------------------------
# The search
# ----------------------------------------------------------------------------------------------

def _check_settings(num_simulations, num_considered, discount, c_visit, c_scale, wide_scale):
    if num_simulations < 1 or num_considered < 1:
        raise ValueError(f"gumbel_search: num_simulations and num_considered must be >= 1, "
                         f"got {num_simulations} and {num_considered}")
    if not 0.0 <= discount <= 1.0:  # False for NaN too
        raise ValueError(f"gumbel_search: discount must be in [0, 1], got {discount}")
    for name, x in (("c_visit", c_visit), ("c_scale", c_scale), ("wide_scale", wide_scale)):
        if not 0.0 <= x < math.inf:
            raise ValueError(f"gumbel_search: {name} must be finite and >= 0, got {x}")


def _check_numbers(value, policy, gumbel, invalid, continuous):
    """Refuse what would turn the whole search into NaN: a non-finite root value, NaN or +inf logits (-inf is an
    action ruled out), non-finite mu, sigma or gumbel, a negative sigma, and a root with no valid action. All in
    one sync, before the loop."""
    finite = lambda x: torch.isfinite(x).all()
    checks = {"root value is NaN or inf": ~finite(value)}
    if continuous:
        mu, sigma = policy
        checks["policy mu is NaN or inf"] = ~finite(mu)
        checks["policy sigma is NaN, inf or negative"] = ~finite(sigma) | (sigma < 0).any()
    else:
        checks["root logits hold NaN or +inf (-inf rules an action out)"] = ~(policy < math.inf).all()
    if gumbel is not None:
        checks["gumbel noise is NaN or inf"] = ~finite(gumbel)
    if invalid is not None:
        checks["a root has every action marked invalid; at least one must be valid"] = invalid.all(-1).any()
    failed = [name for name, bad in zip(checks, torch.stack(list(checks.values())).tolist()) if bad]
    if failed:
        raise ValueError(f"gumbel_search: {'; '.join(failed)}")


def _check_root(value, logits, state, invalid):
    if logits.dim() != 2 or value.shape != logits.shape[:1] or state.shape[:1] != logits.shape[:1]:
        raise ValueError(f"gumbel_search: expected root value [B], logits [B, A] and state [B, ...], got "
                         f"{tuple(value.shape)}, {tuple(logits.shape)} and {tuple(state.shape)}; pass "
                         f"initial_inference's output for a batch of B states")
    if invalid is not None and invalid.shape != logits.shape:
        raise ValueError(f"gumbel_search: invalid must be a bool mask shaped like the logits "
                         f"{tuple(logits.shape)}, got {tuple(invalid.shape)}")


def _check_step(r, v, policy, next_state, state, logits, continuous):
    B, A = logits.shape
    expect = "(mu, sigma) each [B, action_dim]" if continuous else f"logits [B, A] = {(B, A)}"
    shapes = [tuple(p.shape) for p in policy] if isinstance(policy, (tuple, list)) else tuple(policy.shape)
    ok_policy = (isinstance(policy, (tuple, list)) and len(policy) == 2 and all(p.shape[0] == B for p in policy)
                 if continuous else tuple(policy.shape) == (B, A))
    if r.shape != (B,) or v.shape != (B,) or next_state.shape != state.shape or not ok_policy:
        raise ValueError(f"gumbel_search: recurrent_fn must return (reward [B], value [B], policy {expect}, "
                         f"next_state shaped like the root state {tuple(state.shape)}); got reward "
                         f"{tuple(r.shape)}, value {tuple(v.shape)}, policy {shapes}, next_state "
                         f"{tuple(next_state.shape)}")


@torch.no_grad()
def gumbel_search(root, recurrent_fn, num_simulations: int = 32, num_considered: int = 16, *,
                  gumbel=None, invalid=None, discount: float = 0.99, c_visit: float = 50.0,
                  c_scale: float = 0.1, evaluation: bool = False, generator=None,
                  num_policy_samples: int = 4, num_wide_samples: int = 12, wide_scale: float = 3.0,
                  num_interior_samples: int = 2) -> SearchOutput:
    """Search B roots at once; one recurrent_fn call per simulation for the whole batch.

    root: Root (or zeronet.NetOutput) with value [B], policy (logits [B, A] or (mu, sigma) [B, action_dim])
        and state [B, ...].
    recurrent_fn(state [B, ...], action) -> (reward [B], value [B], policy, next_state [B, ...]); action is
        long [B] (discrete) or float [B, action_dim] (continuous); policy as in root.
    gumbel: [B, A] noise to use as is (tests, exact comparisons); None draws it from `generator`
        (a torch.Generator on root's device, or the global RNG), or uses zeros when evaluation=True.
    invalid: [B, A] bool, True = illegal at the root (discrete only); such actions get 0 visits, 0 weight.
    evaluation: no Gumbel noise, and continuous candidates all sampled from the policy itself.
    Continuous: K = num_policy_samples + num_wide_samples root candidates (EZ-V2: 4 + 12), each expanded
    interior node samples num_interior_samples children (EZ-V2: 2).
    Raises ValueError at the entry for a NaN or inf root value, mu, sigma or gumbel, NaN or +inf logits, a negative
    sigma or a discount outside [0, 1]; and once at the end for a NaN or inf reward or value from recurrent_fn.
    """
    continuous = isinstance(root.policy, (tuple, list))
    value, state = root.value, root.state
    device = value.device
    candidates = None
    _check_settings(num_simulations, num_considered, discount, c_visit, c_scale, wide_scale)
    if continuous:
        if invalid is not None:
            raise ValueError("gumbel_search: `invalid` masks discrete actions; continuous candidates are all valid")
        _check_numbers(value, root.policy, gumbel, None, continuous)
        mu, sigma = root.policy
        candidates = root_candidates(mu, sigma, num_policy_samples, num_wide_samples, wide_scale,
                                     evaluation, generator)  # [B, K, dim]
        logits = torch.zeros(candidates.shape[:2], device=device, dtype=value.dtype)  # uniform prior (EZ-V2)
        if num_interior_samples > logits.shape[1]:
            raise ValueError(f"gumbel_search: num_interior_samples ({num_interior_samples}) cannot exceed the "
                             f"number of root candidates ({logits.shape[1]})")
    else:
        logits = root.policy
    _check_root(value, logits, state, invalid)
    if not continuous:
        _check_numbers(value, logits, gumbel, invalid, continuous)
    n = num_simulations
    valid = torch.ones_like(logits, dtype=torch.bool) if invalid is None else ~invalid

    if gumbel is None:
        gumbel = torch.zeros_like(logits)
        if not evaluation:  # fresh noise every call: g = -log(E), E ~ Exp(1)
            e = torch.empty_like(logits).exponential_(generator=generator)
            gumbel = -torch.log(e.clamp(min=torch.finfo(e.dtype).tiny))
    elif gumbel.shape != logits.shape:
        raise ValueError(f"gumbel_search: gumbel must be shaped like the root logits {tuple(logits.shape)}, "
                         f"got {tuple(gumbel.shape)}")

    return _search(value, logits, state, valid, gumbel, candidates, recurrent_fn, n, num_considered,
                   discount, c_visit, c_scale, num_interior_samples, generator)


# fields of the edge table: one row of A entries per field for every node's children
VISITS, VALUE_SUM, REWARD, LOGIT, PRIOR, VALID = range(6)


def _search(value, logits, state, valid, gumbel, candidates, recurrent_fn, n, num_considered,
            discount, c_visit, c_scale, num_interior_samples, generator) -> SearchOutput:
    """The search core shared by discrete actions and continuous candidates."""
    B, A = logits.shape
    device, dtype = value.device, value.dtype
    continuous = candidates is not None
    b = torch.arange(B, device=device)

    # --- the tree: node 0 = root, node s+1 = expanded at simulation s, node n+1 = scratch for padding.
    # Everything selection reads about a node's children sits in one table, edges[b, node, field, child],
    # so one index_select fetches it: N (visits), W (sum of the returns backed up through the edge, from
    # the child on: Q = r + discount * W / N), r, the prior logit, pi = softmax(logits), and 1 if it exists.
    T, scratch = n + 2, n + 1
    edges = torch.zeros((B, T, 6, A), dtype=dtype, device=device)
    edges[:, :, VALID] = 1.0
    child_index = torch.full((B, T, A), -1, dtype=torch.long, device=device)  # node id of each child, -1 = none
    raw_value = torch.zeros((B, T), dtype=dtype, device=device)              # v_hat(node) from the network
    states = state.new_empty((B, T) + state.shape[1:])                       # [B, T, ...] latent of each node
    if continuous:
        child_action = candidates.new_zeros((B, T, A, candidates.shape[-1]))  # [B, T, A, dim]
        child_action[:, 0] = candidates
        # interior nodes get num_interior_samples children with a uniform prior; the other slots do not exist
        edges[:, 1:, VALID, num_interior_samples:] = 0.0
        edges[:, 1:, PRIOR, :num_interior_samples] = 1.0 / num_interior_samples

    root_logits = logits.clamp(min=LOW_LOGIT).masked_fill(~valid, LOW_LOGIT)
    root_logits = root_logits - root_logits.amax(-1, keepdim=True)  # a constant shift changes nothing (mctx)
    edges[:, 0, LOGIT], edges[:, 0, VALID] = root_logits, valid.to(dtype)
    edges[:, 0, PRIOR] = softmax(root_logits.masked_fill(~valid, -math.inf))
    raw_value[:, 0], states[:, 0] = value, state
    root_returns = value.clone()  # v_hat + every return backed up to the root (SVE, eq. 2)

    # the root child picked at simulation s has considered[b, s] visits, so that path is at most
    # 1 + considered[b, s] edges long: this bounds the depth loop without a sync per step
    num_valid = valid.sum(-1)
    considered = considered_visits_table(n, num_considered, device)[num_valid.clamp(max=num_considered)]  # [B, n]
    max_depth = (1 + considered.amax(0)).tolist()  # one sync, before the loop

    # node j of tree b is row b * T + j of these flat views (index_select on rows is the fast gather on CPU)
    rows_of = lambda node: b * T + node  # [B] -> [B]
    edges_rows, edges_flat = edges.view(B * T, 6, A), edges.view(-1)
    child_index_flat, raw_value_flat = child_index.view(-1), raw_value.view(-1)
    states_rows = states.view((B * T,) + state.shape[1:])
    field_index = lambda rows, field, action: (rows * 6 + field) * A + action  # into edges_flat

    def children(rows):
        """What selection needs about the children of the nodes at `rows` [B]: each [B, A]."""
        e = edges_rows.index_select(0, rows)  # [B, 6, A]
        n_child, ok = e[:, VISITS], e[:, VALID] > 0
        q = e[:, REWARD] + discount * e[:, VALUE_SUM] / n_child.clamp(min=1)
        cq = completed_q(raw_value_flat.index_select(0, rows), q, n_child, e[:, PRIOR])
        return cq, n_child, e[:, LOGIT], ok, sigma_transform(cq, n_child, ok, c_visit, c_scale)

    for s in range(n):
        # --- selection: walk down until an unexpanded child; elements that stopped just wait
        node = torch.zeros(B, dtype=torch.long, device=device)
        active = torch.ones(B, dtype=torch.bool, device=device)
        parent, action = node, node
        path_rows, path_actions, on_path = [], [], []
        for depth in range(max_depth[s]):
            rows = rows_of(node)
            _, n_child, lg, ok, sq = children(rows)
            if depth == 0:
                a = root_action(gumbel, lg, sq, n_child, considered[:, s], ok)
            else:
                a = interior_action(lg, sq, n_child, ok)
            a = torch.where(active, a, action)
            child = child_index_flat.index_select(0, rows * A + a)
            parent, action = torch.where(active, node, parent), a
            path_rows.append(torch.where(active, rows, rows_of(scratch)))  # off the path: write to scratch
            path_actions.append(a)
            on_path.append(active)
            active = active & (child >= 0)
            node = torch.where(active, child, node)

        # --- expansion: one model call for the batch; the new node is s + 1 in every tree
        new, parent_rows = s + 1, rows_of(parent)
        child_index_flat.index_fill_(0, parent_rows * A + action, new)
        act = child_action.view(-1, child_action.shape[-1]).index_select(0, parent_rows * A + action) \
            if continuous else action  # [B, dim] or [B]
        r, v, policy, next_state = recurrent_fn(states_rows.index_select(0, parent_rows), act)
        if s == 0:
            _check_step(r, v, policy, next_state, state, logits, continuous)
        states[:, new], raw_value[:, new] = next_state, v
        edges_flat.index_copy_(0, field_index(parent_rows, REWARD, action), r.to(dtype))
        if continuous:
            child_action[:, new, :num_interior_samples] = sample_squashed_gaussian(
                policy[0], policy[1], num_interior_samples, generator)
        else:
            edges[:, new, LOGIT] = policy.clamp(min=LOW_LOGIT)
            edges[:, new, PRIOR] = softmax(edges[:, new, LOGIT])

        # --- backup: G = v at the new leaf, G <- r + discount * G up each edge; every edge on the path
        # gets one more visit and the return from its child on, and the root gets the last G
        path_rows, path_actions = torch.stack(path_rows, 1), torch.stack(path_actions, 1)  # [B, D]
        on_path = torch.stack(on_path, 1)                                                  # [B, D]
        rewards = edges_flat.index_select(0, field_index(path_rows, REWARD, path_actions).view(-1)).view(B, -1)
        from_child, g = torch.empty_like(rewards), v
        for d in reversed(range(rewards.shape[1])):
            from_child[:, d] = g
            g = torch.where(on_path[:, d], rewards[:, d] + discount * g, v)
        edges_flat.index_add_(0, field_index(path_rows, VISITS, path_actions).view(-1),
                              torch.ones_like(rewards).view(-1))
        edges_flat.index_add_(0, field_index(path_rows, VALUE_SUM, path_actions).view(-1), from_child.view(-1))
        root_returns += g

    # --- outputs at the root. Every reward and value recurrent_fn returned is in some return backed up to the
    # root, so one check here (one sync per call) finds a NaN or inf one from any simulation.
    if not bool(torch.isfinite(root_returns).all()):
        raise ValueError("gumbel_search: recurrent_fn returned a NaN or inf reward or value, so a root's search "
                         "value is not finite; check the network's outputs (NaN weights, an exploding loss)")
    cq, n_child, lg, ok, sq = children(rows_of(torch.zeros(B, dtype=torch.long, device=device)))
    weights = softmax((lg + sq).masked_fill(~ok, -math.inf))
    chosen = root_action(gumbel, lg, sq, n_child, n_child.amax(-1), ok)  # most visited, ties by score
    return SearchOutput(
        action=chosen, action_weights=weights, visit_counts=n_child, search_value=root_returns / (1 + n),
        completed_q=cq, continuous_action=candidates[b, chosen] if continuous else None, candidates=candidates)
