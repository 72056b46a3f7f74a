"""Properties of the batched Gumbel search (mctx's tests), on random inputs over several seeds."""
import math

import pytest
import torch

from minizero.mcts import (Root, completed_q, gumbel_search, mixed_value, sequential_halving_schedule,
                           sigma_transform)

SEEDS = [0, 1, 2, 3]


# ----------------------------------------------------------------------------------------------
# A random deterministic MDP as the model: state = integer id, tables for everything else
# ----------------------------------------------------------------------------------------------

class TableModel:
    """next = T[s, a], reward = R[s, a], value = V[next], logits = L[next]; batch elements are independent."""

    def __init__(self, num_states, num_actions, seed, dtype=torch.float32, neginf_logits=False):
        g = torch.Generator().manual_seed(seed)
        self.T = torch.randint(num_states, (num_states, num_actions), generator=g)
        self.R = torch.randn(num_states, num_actions, generator=g, dtype=dtype)
        self.V = torch.randn(num_states, generator=g, dtype=dtype)
        self.L = 2 * torch.randn(num_states, num_actions, generator=g, dtype=dtype)
        if neginf_logits:
            self.L[torch.rand(num_states, num_actions, generator=g) < 0.3] = -math.inf
        self.calls = 0

    def root(self, states):
        return Root(value=self.V[states], policy=self.L[states].clone(), state=states)

    def __call__(self, state, action):
        self.calls += 1
        nxt = self.T[state, action]
        return self.R[state, action], self.V[nxt], self.L[nxt].clone(), nxt


def make_problem(seed, B=8, A=6, num_states=20, dtype=torch.float32, with_invalid=False, **kw):
    model = TableModel(num_states, A, seed, dtype, **kw)
    g = torch.Generator().manual_seed(100 + seed)
    states = torch.randint(num_states, (B,), generator=g)
    gumbel = -torch.log(torch.empty(B, A, dtype=dtype).exponential_(generator=g))
    invalid = None
    if with_invalid:
        invalid = torch.rand(B, A, generator=g) < 0.4
        invalid[torch.arange(B), torch.randint(A, (B,), generator=g)] = False  # keep one valid per root
    return model, states, gumbel, invalid


def expected_root_visits(n, k):
    """Sorted (descending) root visit counts implied by the schedule: entry c appears once per action
    that ends with more than c visits."""
    seq = sequential_halving_schedule(n, k)
    return sorted([sum(seq.count(c) > i for c in range(n)) for i in range(max(k, 1))], reverse=True)


# ----------------------------------------------------------------------------------------------
# Sequential Halving schedule
# ----------------------------------------------------------------------------------------------

def test_schedule_known_cases():
    assert sequential_halving_schedule(24, 8) == [0] * 8 + [1] * 4 + [2] * 4 + [3, 3, 4, 4, 5, 5, 6, 6]
    assert expected_root_visits(32, 16) == [4] * 4 + [2] * 4 + [1] * 8
    assert sequential_halving_schedule(10, 3) == [0, 0, 0, 1, 1, 2, 2, 3, 3, 4]  # m not a power of two
    assert sequential_halving_schedule(20, 5) == [0] * 5 + [1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7, 8]
    assert sequential_halving_schedule(8, 16) == [0] * 8  # fewer simulations than considered actions
    assert sequential_halving_schedule(5, 1) == [0, 1, 2, 3, 4]


@pytest.mark.parametrize("n,m", [(32, 16), (50, 7), (17, 6), (64, 12), (9, 2), (100, 3)])
def test_schedule_is_realisable(n, m):
    """Every entry can be met: some action has exactly that many visits when the entry comes up, the first
    min(m, n) simulations visit distinct actions, and later phases never consider more actions."""
    seq = sequential_halving_schedule(n, m)
    assert len(seq) == n and seq[:min(m, n)] == [0] * min(m, n)
    visits = [0] * m
    for c in seq:
        assert c in visits
        visits[visits.index(c)] += 1
    assert sum(visits) == n
    counts = [seq.count(c) for c in range(max(seq) + 1)]
    assert all(a >= b for a, b in zip(counts, counts[1:]))


# ----------------------------------------------------------------------------------------------
# Root visits, considered set, invalid actions, weights
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("n,m", [(32, 16), (24, 4), (20, 3), (7, 5)])
def test_root_visits_sum_to_n_with_the_schedules_multiset(seed, n, m):
    model, states, gumbel, invalid = make_problem(seed, B=8, A=10, with_invalid=True)
    out = gumbel_search(model.root(states), model, n, m, gumbel=gumbel, invalid=invalid)
    assert torch.equal(out.visit_counts.sum(-1), torch.full((8,), float(n)))
    num_valid = (~invalid).sum(-1)
    for i in range(8):
        k = min(m, int(num_valid[i]))
        got = sorted(out.visit_counts[i].long().tolist(), reverse=True)[:k]
        assert got == expected_root_visits(n, k)[:k]


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("n,m", [(32, 4), (32, 16), (3, 5)])
def test_only_the_top_m_by_gumbel_plus_logits_are_visited(seed, n, m):
    model, states, gumbel, invalid = make_problem(seed, B=8, A=10, with_invalid=True)
    root = model.root(states)
    out = gumbel_search(root, model, n, m, gumbel=gumbel, invalid=invalid)
    score = (gumbel + root.policy).masked_fill(invalid, -math.inf)
    for i in range(8):
        k = min(m, int((~invalid[i]).sum()), n)
        top = set(score[i].topk(k).indices.tolist())
        assert set(out.visit_counts[i].nonzero().flatten().tolist()) == top


@pytest.mark.parametrize("seed", SEEDS)
def test_invalid_actions_get_no_visits_and_no_weight(seed):
    model, states, gumbel, invalid = make_problem(seed, B=16, A=8, with_invalid=True)
    out = gumbel_search(model.root(states), model, 32, 8, gumbel=gumbel, invalid=invalid)
    assert (out.visit_counts[invalid] == 0).all()
    assert (out.action_weights[invalid] == 0).all()
    assert not invalid[torch.arange(16), out.action].any()


@pytest.mark.parametrize("seed", SEEDS)
def test_action_weights_are_a_distribution(seed):
    model, states, gumbel, invalid = make_problem(seed, B=16, A=8, with_invalid=seed % 2 == 0)
    out = gumbel_search(model.root(states), model, 16, 4, gumbel=gumbel, invalid=invalid)
    assert (out.action_weights >= 0).all()
    assert torch.allclose(out.action_weights.sum(-1), torch.ones(16), atol=1e-6)


@pytest.mark.parametrize("seed", SEEDS)
def test_chosen_action_is_a_most_visited_one(seed):
    model, states, gumbel, _ = make_problem(seed, B=16, A=8)
    out = gumbel_search(model.root(states), model, 32, 8, gumbel=gumbel)
    chosen = out.visit_counts[torch.arange(16), out.action]
    assert torch.equal(chosen, out.visit_counts.amax(-1))


# ----------------------------------------------------------------------------------------------
# Invariances, determinism, noise
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", SEEDS)
def test_adding_a_constant_to_the_logits_changes_nothing(seed):
    model, states, gumbel, invalid = make_problem(seed, B=8, A=8, dtype=torch.float64, with_invalid=True)
    a = gumbel_search(model.root(states), model, 32, 8, gumbel=gumbel, invalid=invalid)
    root = model.root(states)
    root.policy = root.policy + 3.0
    model.L += 5.0  # interior priors too
    b = gumbel_search(root, model, 32, 8, gumbel=gumbel, invalid=invalid)
    assert torch.equal(a.visit_counts, b.visit_counts) and torch.equal(a.action, b.action)
    assert torch.allclose(a.action_weights, b.action_weights) and torch.allclose(a.search_value, b.search_value)


@pytest.mark.parametrize("seed", SEEDS)
def test_deterministic_without_noise_and_reproducible_with_a_seed(seed):
    model, states, _, _ = make_problem(seed, B=8, A=8)
    a = gumbel_search(model.root(states), model, 32, 8, evaluation=True)
    b = gumbel_search(model.root(states), model, 32, 8, evaluation=True)
    assert torch.equal(a.visit_counts, b.visit_counts) and torch.equal(a.action_weights, b.action_weights)
    c = gumbel_search(model.root(states), model, 32, 8, generator=torch.Generator().manual_seed(seed))
    d = gumbel_search(model.root(states), model, 32, 8, generator=torch.Generator().manual_seed(seed))
    assert torch.equal(c.visit_counts, d.visit_counts) and torch.equal(c.action_weights, d.action_weights)


def test_each_call_draws_fresh_noise():
    """LightZero's Gumbel tree reuses one seeded noise every search; ours advances the generator."""
    model, states, _, _ = make_problem(0, B=32, A=8)
    gen = torch.Generator().manual_seed(0)
    a = gumbel_search(model.root(states), model, 8, 4, generator=gen)
    b = gumbel_search(model.root(states), model, 8, 4, generator=gen)
    assert not torch.equal(a.visit_counts, b.visit_counts)


@pytest.mark.parametrize("seed", SEEDS)
def test_m_equal_1_sends_every_visit_to_argmax_gumbel_plus_logits(seed):
    model, states, gumbel, _ = make_problem(seed, B=8, A=8)
    root = model.root(states)
    out = gumbel_search(root, model, 16, 1, gumbel=gumbel)
    best = (gumbel + root.policy).argmax(-1)
    assert torch.equal(out.visit_counts[torch.arange(8), best], torch.full((8,), 16.0))
    assert torch.equal(out.action, best)


# ----------------------------------------------------------------------------------------------
# Values: policy improvement, v_mix, search value
# ----------------------------------------------------------------------------------------------

def bandit(q, logits, v_hat):
    """A one-step bandit with exact q: reward q[a], then a terminal state (reward 0, value 0). The state is
    the q table with a 'done' flag appended, so each root carries its own bandit."""
    B, A = q.shape
    root = Root(value=v_hat, policy=logits, state=torch.cat([q, torch.zeros(B, 1)], 1))
    def rec(state, action):
        done = state[:, -1] > 0
        reward = torch.where(done, 0.0, state[torch.arange(len(state)), action])
        return reward, torch.zeros(len(state)), torch.zeros(len(state), A), torch.cat([state[:, :-1], torch.ones(len(state), 1)], 1)
    return root, rec


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("m", [4, 8])
def test_policy_improvement_on_an_exact_q_bandit(seed, m):
    g = torch.Generator().manual_seed(seed)
    B, A = 64, 8
    q, logits = torch.randn(B, A, generator=g), 2 * torch.randn(B, A, generator=g)
    gumbel = -torch.log(torch.empty(B, A).exponential_(generator=g))
    root, rec = bandit(q, logits, torch.randn(B, generator=g))
    out = gumbel_search(root, rec, 32, m, gumbel=gumbel, discount=0.9)
    b = torch.arange(B)
    assert (q[b, out.action] >= q[b, (gumbel + logits).argmax(-1)] - 1e-6).all()
    prior = torch.softmax(logits, -1)
    assert ((out.action_weights * out.completed_q).sum(-1) >= (prior * out.completed_q).sum(-1) - 1e-5).all()
    if m == A:  # every action visited: completed Q is the true q
        assert torch.allclose(out.completed_q, q, atol=1e-6)
        assert ((out.action_weights * q).sum(-1) >= (prior * q).sum(-1) - 1e-5).all()


@pytest.mark.parametrize("seed", SEEDS)
def test_v_mix_with_zero_visits_is_v_hat(seed):
    g = torch.Generator().manual_seed(seed)
    B, A = 16, 6
    v_hat, q, logits = torch.randn(B, generator=g), torch.randn(B, A, generator=g), torch.randn(B, A, generator=g)
    prior = torch.softmax(logits, -1)
    visits = torch.zeros(B, A)
    assert torch.equal(mixed_value(v_hat, q, visits, prior), v_hat)
    assert torch.equal(completed_q(v_hat, q, visits, prior), v_hat[:, None].expand(B, A))
    # with visits: (v_hat + sum N * sum_visited pi q / sum_visited pi) / (1 + sum N)
    visits = torch.randint(0, 3, (B, A), generator=g).float()
    pi = prior * (visits > 0)
    weighted = (pi * q).sum(-1) / pi.sum(-1).clamp(min=1e-30)
    expect = (v_hat + visits.sum(-1) * weighted) / (1 + visits.sum(-1))
    assert torch.allclose(mixed_value(v_hat, q, visits, prior), expect, atol=1e-6)
    assert torch.equal(completed_q(v_hat, q, visits, prior)[visits > 0], q[visits > 0])


def test_sigma_transform_rescales_over_valid_children():
    cq = torch.tensor([[1.0, 3.0, 2.0, 100.0]])
    valid = torch.tensor([[True, True, True, False]])
    visits = torch.tensor([[2.0, 5.0, 0.0, 0.0]])
    out = sigma_transform(cq, visits, valid, c_visit=50.0, c_scale=0.1)
    assert torch.allclose(out, torch.tensor([[0.0, 5.5, 2.75, 0.0]]))


@pytest.mark.parametrize("seed", SEEDS)
def test_search_value_is_exact_on_a_deterministic_chain(seed):
    """Every action leads to state t+1 with reward r_t and V exact: each backed-up return is V(root)."""
    g = torch.Generator().manual_seed(seed)
    L, A, gamma = 40, 4, 0.95
    r = torch.randn(L + 1, generator=g, dtype=torch.float64)
    V = torch.zeros(L + 2, dtype=torch.float64)
    for t in reversed(range(L + 1)):
        V[t] = r[t] + gamma * V[t + 1]
    logits = torch.randn(L + 2, A, generator=g, dtype=torch.float64)
    def rec(state, action):
        return r[state], V[state + 1], logits[state + 1], state + 1
    starts = torch.tensor([0, 3, 5])
    root = Root(value=V[starts], policy=logits[starts], state=starts)
    out = gumbel_search(root, rec, 32, 4, discount=gamma, generator=torch.Generator().manual_seed(seed))
    assert torch.allclose(out.search_value, V[starts], atol=1e-10)
    visited = out.visit_counts > 0
    assert torch.allclose(out.completed_q[visited], (r[starts][:, None] + gamma * V[starts + 1][:, None])
                          .expand(3, A)[visited], atol=1e-10)


@pytest.mark.parametrize("seed", SEEDS)
def test_batch_elements_are_independent(seed):
    model, states, gumbel, invalid = make_problem(seed, B=6, A=8, dtype=torch.float64, with_invalid=True)
    out = gumbel_search(model.root(states), model, 24, 8, gumbel=gumbel, invalid=invalid)
    for i in range(6):
        one = gumbel_search(model.root(states[i:i + 1]), model, 24, 8, gumbel=gumbel[i:i + 1],
                            invalid=invalid[i:i + 1])
        assert torch.equal(one.visit_counts[0], out.visit_counts[i]) and one.action[0] == out.action[i]
        assert torch.allclose(one.action_weights[0], out.action_weights[i])
        assert torch.allclose(one.search_value[0], out.search_value[i])


def test_one_model_call_per_simulation():
    model, states, gumbel, _ = make_problem(0, B=16, A=8)
    gumbel_search(model.root(states), model, 20, 8, gumbel=gumbel)
    assert model.calls == 20


# ----------------------------------------------------------------------------------------------
# Against a plain per-root reference (dict tree, Python floats) written from mctx's formulas
# ----------------------------------------------------------------------------------------------

def reference_search(model, s0, gumbel, invalid, n, m, discount, c_visit=50.0, c_scale=0.1):
    """Unbatched Gumbel MuZero on one root; returns root visit counts and search value."""
    A = len(gumbel)
    def new_node(s, r, v, logits):
        return dict(s=s, r=r, v=v, N=1, W=v, logits=logits, kids={})
    def sigma_q(node, valid):
        lg = [node["logits"][a] if valid[a] else -math.inf for a in range(A)]
        mx = max(lg)
        pi = [math.exp(x - mx) for x in lg]
        pi = [max(p / sum(pi), 1e-300) for p in pi]
        N = [node["kids"][a]["N"] if a in node["kids"] else 0 for a in range(A)]
        q = {a: k["r"] + discount * k["W"] / k["N"] for a, k in node["kids"].items()}
        sn = sum(N)
        v_mix = node["v"] if sn == 0 else (node["v"] + sn * sum(pi[a] * q[a] for a in q) / sum(pi[a] for a in q)) / (1 + sn)
        cq = [q.get(a, v_mix) for a in range(A)]
        lo, hi = min(cq[a] for a in range(A) if valid[a]), max(cq[a] for a in range(A) if valid[a])
        return [(c_visit + max(N)) * c_scale * (c - lo) / max(hi - lo, 1e-8) for c in cq], N, lg
    valid = [not x for x in invalid]
    root_logits = [float(model.L[s0, a]) for a in range(A)]
    mx = max(x for x, ok in zip(root_logits, valid) if ok)
    root = new_node(s0, 0.0, float(model.V[s0]), [x - mx for x in root_logits])
    table = sequential_halving_schedule(n, min(m, sum(valid)))
    for sim in range(n):
        node, path = root, [root]
        while True:
            sq, N, lg = sigma_q(node, valid if node is root else [True] * A)
            if node is root:
                score = [max(-1e9, gumbel[a] + lg[a] + sq[a]) if valid[a] and N[a] == table[sim] else -math.inf
                         for a in range(A)]
            else:
                z = [lg[a] + sq[a] for a in range(A)]
                mz = max(z)
                e = [math.exp(x - mz) for x in z]
                score = [e[a] / sum(e) - N[a] / (1 + sum(N)) for a in range(A)]
            a = max(range(A), key=lambda i: (score[i], -i))
            if a not in node["kids"]:
                break
            node = node["kids"][a]
            path.append(node)
        s = int(model.T[node["s"], a])
        leaf = new_node(s, float(model.R[node["s"], a]), float(model.V[s]), model.L[s].tolist())
        node["kids"][a] = leaf
        path.append(leaf)
        G = leaf["v"]
        for i in reversed(range(len(path) - 1)):
            G = path[i + 1]["r"] + discount * G
            path[i]["N"] += 1
            path[i]["W"] += G
    visits = [root["kids"][a]["N"] if a in root["kids"] else 0 for a in range(A)]
    return visits, root["W"] / root["N"]


@pytest.mark.parametrize("seed", SEEDS)
def test_matches_a_plain_per_root_reference(seed):
    model, states, gumbel, invalid = make_problem(seed, B=6, A=5, num_states=12, dtype=torch.float64,
                                                  with_invalid=True)
    out = gumbel_search(model.root(states), model, 24, 4, gumbel=gumbel, invalid=invalid, discount=0.9)
    for i in range(6):
        visits, value = reference_search(model, int(states[i]), gumbel[i].tolist(), invalid[i].tolist(), 24, 4, 0.9)
        assert out.visit_counts[i].long().tolist() == visits
        assert math.isclose(float(out.search_value[i]), value, rel_tol=1e-9, abs_tol=1e-9)


# ----------------------------------------------------------------------------------------------
# Continuous actions
# ----------------------------------------------------------------------------------------------

class ContinuousModel:
    """Gives every new node a fresh id (the state), so the test can see which actions each node expands."""

    def __init__(self, B, dim, seed):
        g = torch.Generator().manual_seed(seed)
        self.mu, self.sigma = torch.randn(B, dim, generator=g), torch.rand(B, dim, generator=g) + 0.2
        self.w = torch.randn(dim, generator=g)
        self.next_id, self.edges = B, []

    def root(self):
        B = len(self.mu)
        return Root(value=torch.zeros(B), policy=(self.mu, self.sigma), state=torch.arange(B))

    def __call__(self, state, action):
        B = len(state)
        ids = torch.arange(self.next_id, self.next_id + B)
        self.next_id += B
        self.edges += list(zip(state.tolist(), map(tuple, action.tolist())))
        return action @ self.w, torch.sin(action.sum(-1)), (self.mu + 0.1, self.sigma), ids


@pytest.mark.parametrize("seed", SEEDS)
def test_continuous_candidates_lie_in_range_and_interior_nodes_expand_two_children(seed):
    B, dim = 8, 3
    model = ContinuousModel(B, dim, seed)
    out = gumbel_search(model.root(), model, 32, 16, generator=torch.Generator().manual_seed(seed))
    assert out.candidates.shape == (B, 16, dim) and out.action_weights.shape == (B, 16)
    assert (out.candidates.abs() <= 0.999).all()
    assert torch.equal(out.continuous_action, out.candidates[torch.arange(B), out.action])
    assert torch.equal(out.visit_counts.sum(-1), torch.full((B,), 32.0))
    children = {}
    for parent, action in model.edges:
        assert all(abs(x) <= 0.999 + 1e-6 for x in action)  # float32 0.999
        children.setdefault(parent, set()).add(action)
    for parent, acts in children.items():
        if parent < B:  # a root: its actions are its candidates
            assert acts <= set(map(tuple, out.candidates[parent].tolist()))
        else:
            assert len(acts) <= 2
    assert any(p >= B for p in children)  # the search did go below the root


def test_continuous_evaluation_samples_all_candidates_from_the_policy():
    """At evaluation the 12 'wide' candidates use sigma, not 3 sigma: their spread pre-tanh matches."""
    B, dim = 512, 2
    mu, sigma = torch.zeros(B, dim), torch.full((B, dim), 0.3)
    root = Root(value=torch.zeros(B), policy=(mu, sigma), state=torch.zeros(B, 1))
    rec = lambda s, a: (torch.zeros(len(s)), torch.zeros(len(s)), (mu, sigma), s)
    gen = torch.Generator().manual_seed(0)
    train = gumbel_search(root, rec, 4, 4, generator=gen).candidates
    ev = gumbel_search(root, rec, 4, 4, generator=gen, evaluation=True).candidates
    std = lambda c: torch.atanh(c).std().item()
    assert abs(std(train[:, :4]) - 0.3) < 0.03 and std(train[:, 4:]) > 0.7
    assert abs(std(ev[:, 4:]) - 0.3) < 0.03


# ----------------------------------------------------------------------------------------------
# Robustness and a known MDP
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", SEEDS)
def test_no_nan_with_minus_infinity_logits(seed):
    model, states, gumbel, _ = make_problem(seed, B=8, A=6, neginf_logits=True)
    root = model.root(states)
    root.policy[:, 0] = -math.inf
    root.policy[0, :] = -math.inf  # even a root whose logits are all -inf
    out = gumbel_search(root, model, 32, 6, gumbel=gumbel)
    for t in (out.action_weights, out.completed_q, out.search_value, out.visit_counts):
        assert torch.isfinite(t).all()
    assert torch.allclose(out.action_weights.sum(-1), torch.ones(8), atol=1e-6)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("A,delay", [(2, 3), (3, 1), (4, 1)])
def test_a_perfect_model_of_a_small_mdp_finds_the_optimal_action(seed, A, delay):
    """Root actions 'grab' (0.5), 'small' (0.2), 'tiny' (0.1) pay at once and end the episode; 'go' pays 0,
    then 0 for `delay` - 1 more steps, then 1. The value head knows nothing (0) and the prior is flat, so
    only looking delay + 1 steps ahead finds 'go'. Action indices are shuffled per root."""
    gamma = 0.97
    g = torch.Generator().manual_seed(seed)
    labels = torch.stack([torch.randperm(A, generator=g) for _ in range(8)])  # index -> kind, per root
    pays = torch.tensor([0.5, 0.2, 0.1][:A - 1] + [0.0])  # kind A-1 is 'go'
    def rec(state, action):  # state: 0 root, 1..delay along the way, -1 terminal
        kind = labels[torch.arange(len(state)), action]
        reward = torch.where(state == 0, pays[kind], torch.where(state == delay, 1.0, 0.0))
        reward = torch.where(state < 0, 0.0, reward)
        nxt = torch.where(state == 0, torch.where(kind == A - 1, 1, -1),
                          torch.where((state > 0) & (state < delay), state + 1, -1))
        return reward, torch.zeros(len(state)), torch.zeros(len(state), A), nxt
    root = Root(value=torch.zeros(8), policy=torch.zeros(8, A), state=torch.zeros(8, dtype=torch.long))
    out = gumbel_search(root, rec, 32, A, discount=gamma, evaluation=True)
    assert (labels[torch.arange(8), out.action] == A - 1).all()


def test_bad_inputs_raise_value_errors():
    model, states, gumbel, _ = make_problem(0, B=4, A=6)
    root = model.root(states)
    with pytest.raises(ValueError, match="gumbel"):
        gumbel_search(root, model, 8, 4, gumbel=gumbel[:, :3])
    with pytest.raises(ValueError, match="invalid"):
        gumbel_search(root, model, 8, 4, invalid=torch.ones(4, 6, dtype=torch.bool))
    with pytest.raises(ValueError, match="logits"):
        gumbel_search(Root(root.value, root.policy[0], root.state), model, 8, 4)
    with pytest.raises(ValueError, match="recurrent_fn must return"):
        gumbel_search(root, lambda s, a: model(s, a)[:2] + (model.L[:4, :3], s), 8, 4)


@pytest.mark.parametrize("case", ["value nan", "value inf", "logits nan", "logits +inf", "gumbel nan", "discount nan",
                                  "discount 2", "mu nan", "sigma negative", "sigma inf"])
def test_non_finite_inputs_and_a_negative_sigma_are_refused_before_the_search(case):
    """Each would turn the search's weights into NaN (or act on nonsense); refused at the entry, before any model call."""
    model, states, gumbel, _ = make_problem(0, B=4, A=6)
    root, kw = model.root(states), {"gumbel": gumbel}
    cont = ContinuousModel(4, 2, 0)
    croot = cont.root()
    what, how = case.split()
    bad = {"nan": math.nan, "inf": math.inf, "+inf": math.inf, "negative": -0.1, "2": 2.0}[how]
    if what == "value":
        root.value[1] = bad
    elif what == "logits":
        root.policy[2, 3] = bad
    elif what == "gumbel":
        kw["gumbel"][0, 0] = bad
    elif what == "discount":
        kw["discount"] = bad
    else:
        mu, sigma = croot.policy
        (mu if what == "mu" else sigma)[1, 0] = bad
        root, model, kw = croot, cont, {}
    calls = []
    with pytest.raises(ValueError, match=what if what != "mu" else "mu is NaN"):
        gumbel_search(root, lambda s, a: calls.append(1) or model(s, a), 8, 4, **kw)
    assert not calls


@pytest.mark.parametrize("bad", [math.nan, math.inf])
@pytest.mark.parametrize("field", ["reward", "value"])
def test_a_non_finite_reward_or_value_from_the_model_is_refused_once_per_call(field, bad):
    """The model's outputs are checked once, after the last simulation: a NaN or inf from any simulation reaches the
    root's backed-up returns, so a late one is caught as well as the first."""
    model, states, gumbel, _ = make_problem(0, B=4, A=6)
    calls = []

    def rec(state, action):
        r, v, logits, nxt = model(state, action)
        calls.append(1)
        if len(calls) == 7:  # the 7th of 8 simulations, in one batch element
            (r if field == "reward" else v)[2] = bad
        return r, v, logits, nxt

    with pytest.raises(ValueError, match="NaN or inf reward or value"):
        gumbel_search(model.root(states), rec, 8, 4, gumbel=gumbel, discount=0.0)
    assert len(calls) == 8
