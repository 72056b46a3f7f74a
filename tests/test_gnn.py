"""Tests for minizero/gnn.py, zeronet.py, supports.py and ezv2.py: shapes, slot-order symmetries, supports,
policy maths, errors, the EZ-V2 baseline."""

import math

import pytest
import torch
import torch.nn.functional as F

from minizero.ezv2 import MonolithicNet, negative_cosine
from minizero.gnn import GNN, ObjectZeroNet, make_net, neighbours
from minizero.supports import (Support, gaussian_params, h_inverse, h_transform, scalar_to_support,
                               squashed_normal_entropy, squashed_normal_log_prob, squashed_normal_sample,
                               support_to_scalar)
from minizero.zeronet import NetConfig, NetOutput

D, H = 16, 32  # small sizes keep the suite fast


def oz_config(K, continuous=False, **kw):
    act = dict(action_dim=3) if continuous else dict(num_actions=5)
    # zero_init_heads=False: zeroed output layers would make the heads constant and the symmetry tests vacuous
    return NetConfig(num_slots=K, slot_dim=D, hidden=H, zero_init_heads=False, zero_init_policy=False, **act, **kw)


def random_action(cfg, B, seed=0):
    g = torch.Generator().manual_seed(seed)
    if cfg.continuous:
        return torch.rand(B, cfg.action_dim, generator=g) * 2 - 1
    return torch.randint(0, cfg.num_actions, (B,), generator=g)


def check_output(out: NetOutput, cfg: NetConfig, B: int, state_shape, root: bool):
    assert tuple(out.state.shape) == (B, *state_shape)
    assert out.value.shape == (B,) and out.value_logits.shape == (B, cfg.value_support.num_bins)
    assert out.reward.shape == (B,)
    if root:
        assert out.reward_logits is None and torch.all(out.reward == 0)
    else:
        assert out.reward_logits.shape == (B, cfg.reward_support.num_bins)
    if cfg.continuous:
        mu, sigma = out.policy
        assert mu.shape == sigma.shape == (B, cfg.action_dim)
    else:
        assert out.policy.shape == (B, cfg.num_actions)
    for t in (out.value, out.reward):
        assert torch.isfinite(t).all()


# ---------------------------------------------------------------- ObjectZeroNet shapes and symmetries

@pytest.mark.parametrize("continuous", [False, True])
@pytest.mark.parametrize("K", [1, 3, 8])
@pytest.mark.parametrize("B", [1, 7])
def test_objectzero_shapes(B, K, continuous):
    torch.manual_seed(0)
    cfg = oz_config(K, continuous)
    net = ObjectZeroNet(cfg)
    root = net.initial_inference(torch.randn(B, K, D))
    check_output(root, cfg, B, (K, D), root=True)
    step = net.recurrent_inference(root.state, random_action(cfg, B))
    check_output(step, cfg, B, (K, D), root=False)


@pytest.mark.parametrize("reward_from", ["next", "transition"])
@pytest.mark.parametrize("edges", ["full", "knn"])
@pytest.mark.parametrize("continuous", [False, True])
def test_permutation_symmetries(edges, continuous, reward_from):
    torch.manual_seed(1)
    K, B = 6, 4
    cfg = oz_config(K, continuous, edges=edges, knn_k=2, reward_from=reward_from)
    net = ObjectZeroNet(cfg)
    slots, action = torch.randn(B, K, D), random_action(cfg, B)
    perm = torch.randperm(K)
    a, b = net.recurrent_inference(slots, action), net.recurrent_inference(slots[:, perm], action)
    torch.testing.assert_close(b.state, a.state[:, perm], atol=1e-5, rtol=0)  # dynamics: equivariant
    for x, y in [(a.value_logits, b.value_logits), (a.reward_logits, b.reward_logits)]:
        torch.testing.assert_close(x, y, atol=1e-5, rtol=0)  # heads: invariant
    pa, pb = (a.policy, b.policy) if continuous else ((a.policy,), (b.policy,))
    for x, y in zip(pa, pb):
        torch.testing.assert_close(x, y, atol=1e-5, rtol=0)
    # the check can fail: an order-dependent function (flattening the slots) is not invariant
    assert (a.state.flatten(1) - b.state.flatten(1)).abs().max() > 1e-3


@pytest.mark.parametrize("K", [1, 4])
@pytest.mark.parametrize("continuous", [False, True])
def test_dynamics_uses_action(K, continuous):
    torch.manual_seed(2)
    cfg = oz_config(K, continuous)
    net = ObjectZeroNet(cfg)
    slots = torch.randn(3, K, D)
    a0 = torch.zeros(3, cfg.action_dim) if continuous else torch.zeros(3, dtype=torch.long)
    a1 = torch.full((3, cfg.action_dim), 0.7) if continuous else torch.full((3,), 4, dtype=torch.long)
    assert (net.dynamics(slots, a0) - net.dynamics(slots, a1)).abs().max() > 1e-3


def test_stacked_frames_shift_the_older_frames_and_predict_only_the_newest():
    """stacked_frames=2 (slot = [older, newest], D/2 each): the next state's older half is the state's newest half,
    exactly; the GNN predicts only D/2 numbers per slot; consistency reads only the newest half."""
    torch.manual_seed(5)
    d = D // 2
    net = ObjectZeroNet(oz_config(4, stacked_frames=2))
    assert net.dynamics_gnn.node_mlp[-1].out_features == d
    slots, a = torch.randn(3, 4, D), torch.full((3,), 1, dtype=torch.long)
    nxt = net.dynamics(slots, a)
    assert nxt.shape == slots.shape and torch.equal(nxt[..., :d], slots[..., d:])
    new = net.dynamics_gnn(slots, net.encode_action(a))
    torch.testing.assert_close(nxt[..., d:], new)
    perm = torch.tensor([3, 1, 0, 2])
    torch.testing.assert_close(net.dynamics(slots[:, perm], a), nxt[:, perm], atol=1e-5, rtol=0)  # equivariant
    target = torch.randn(3, 4, D)
    other = torch.cat([torch.randn(3, 4, d), target[..., d:]], -1)  # the same newest frame, another older one
    torch.testing.assert_close(net.consistency_loss(nxt, target), net.consistency_loss(nxt, other))
    torch.testing.assert_close(net.consistency_loss(nxt, target), ((nxt - target)[..., d:] ** 2).mean((1, 2)))
    with pytest.raises(ValueError, match="stacked_frames"):
        oz_config(4, stacked_frames=3)  # 16 numbers do not split into 3 frames
    old = oz_config(4).to_dict()
    del old["stacked_frames"]  # a checkpoint from before the field: the whole slot is predicted
    assert make_net(old).dynamics_gnn.node_mlp[-1].out_features == D


def test_transition_reward_reads_state_and_action_not_next_state():
    torch.manual_seed(3)
    K = 4
    net = ObjectZeroNet(oz_config(K, reward_from="transition"))
    slots, a0, a1 = torch.randn(3, K, D), torch.zeros(3, dtype=torch.long), torch.full((3,), 4, dtype=torch.long)
    r0 = net.predict_reward(torch.randn(3, K, D), slots, a0)
    torch.testing.assert_close(r0, net.predict_reward(torch.randn(3, K, D), slots, a0))  # next state unused
    assert (r0 - net.predict_reward(None, slots, a1)).abs().max() > 1e-3                 # the action is used
    nxt = ObjectZeroNet(oz_config(K))                                                    # the paper's: r from s'
    s1 = torch.randn(3, K, D)
    torch.testing.assert_close(nxt.predict_reward(s1, slots, a0), nxt.predict_reward(s1, slots, a1))
    with pytest.raises(ValueError, match="reward_from"):
        NetConfig(num_actions=5, reward_from="action")
    with pytest.raises(ValueError, match="arch='objectzero' only"):
        NetConfig(num_actions=5, arch="monolithic", reward_from="transition")


def naive_gnn(gnn: GNN, slots, action):
    """Paper eq. 4 written literally with loops: node(s_i, a, sum_{j != i} edge(s_i, s_j, a))."""
    B, K, _ = slots.shape
    out = []
    for i in range(K):
        msg = torch.zeros(B, gnn.edge_mlp[-1].out_features)
        for j in range(K):
            if j != i:
                msg = msg + gnn.edge_mlp(torch.cat([slots[:, i], slots[:, j], action], -1))
        out.append(gnn.node_mlp(torch.cat([slots[:, i], action, msg], -1)))
    return torch.stack(out, 1)


@pytest.mark.parametrize("K", [1, 2, 5])
def test_batched_gnn_matches_literal_equation(K):
    torch.manual_seed(3)
    gnn = GNN(D, H, D, action_dim=4)
    slots, action = torch.randn(3, K, D), torch.randn(3, 4)
    torch.testing.assert_close(gnn(slots, action), naive_gnn(gnn, slots, action), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(gnn.forward_as_written(slots, action), naive_gnn(gnn, slots, action),
                               atol=1e-5, rtol=1e-5)


def test_fast_forward_matches_eq4_as_written_with_knn_edges_and_no_action():
    torch.manual_seed(6)
    gnn = GNN(D, H, 7, edges="knn", knn_k=2)
    slots = torch.randn(4, 6, D)
    torch.testing.assert_close(gnn(slots), gnn.forward_as_written(slots), atol=1e-5, rtol=1e-5)


def test_single_slot_has_no_edges():
    torch.manual_seed(4)
    gnn = GNN(D, H, D, action_dim=2)
    slots, action = torch.randn(5, 1, D), torch.randn(5, 2)
    assert neighbours(slots).shape == (5, 1, 0)
    expected = gnn.node_mlp(torch.cat([slots[:, 0], action, torch.zeros(5, H)], -1))  # empty message = 0
    torch.testing.assert_close(gnn(slots, action)[:, 0], expected)


# ---------------------------------------------------------------- sparse (knn) edges

@pytest.mark.parametrize("k", [4, 5, 10])
def test_knn_with_all_neighbours_equals_full(k):
    torch.manual_seed(5)
    K = 5
    full = ObjectZeroNet(oz_config(K))
    knn = ObjectZeroNet(oz_config(K, edges="knn", knn_k=k))
    knn.load_state_dict(full.state_dict())
    slots, action = torch.randn(6, K, D), random_action(full.config, 6)
    a, b = full.recurrent_inference(slots, action), knn.recurrent_inference(slots, action)
    torch.testing.assert_close(a.state, b.state, atol=1e-5, rtol=0)
    torch.testing.assert_close(a.value_logits, b.value_logits, atol=1e-5, rtol=0)
    torch.testing.assert_close(a.policy, b.policy, atol=1e-5, rtol=0)


def test_knn_ignores_slots_beyond_k():
    torch.manual_seed(6)
    gnn = GNN(D, H, D, edges="knn", knn_k=1)
    slots = torch.randn(1, 3, D)
    slots[0, 1] = slots[0, 0] + 0.01   # slot 1 is slot 0's nearest neighbour
    slots[0, 2] = slots[0, 0] + 10.0   # slot 2 is far away
    moved = slots.clone()
    moved[0, 2] += 1.0                 # still far: slot 0's output must not change
    assert neighbours(slots, "knn", 1)[0, 0, 0] == 1
    torch.testing.assert_close(gnn(slots)[0, 0], gnn(moved)[0, 0])
    dense = GNN(D, H, D)
    dense.load_state_dict(gnn.state_dict())  # with full edges, slot 2 does reach slot 0
    assert (dense(slots)[0, 0] - dense(moved)[0, 0]).abs().max() > 1e-4


# ---------------------------------------------------------------- supports

def test_h_inverse_inverts_h():
    x = torch.cat([torch.linspace(-300, 300, 1001), torch.tensor([0.0, 1e-3, -1e-3, 1e4])])
    torch.testing.assert_close(h_inverse(h_transform(x)), x, atol=1e-4, rtol=1e-5)
    torch.testing.assert_close(h_transform(torch.tensor([3.0])), torch.tensor([1.003]))  # sqrt(4) - 1 + 0.003


@pytest.mark.parametrize("support", [Support(-299, 299, 51), Support(-2, 2, 51), Support(0, 10, 7)])
def test_scalar_support_round_trip(support):
    x = torch.linspace(support.min, support.max, 333).view(3, 111)
    target = scalar_to_support(x, support)
    assert target.shape == (3, 111, support.num_bins)
    torch.testing.assert_close(target.sum(-1), torch.ones(3, 111))
    assert (target >= 0).all() and ((target > 0).sum(-1) <= 2).all()
    back = support_to_scalar(torch.log(target), support)  # log two-hot: softmax gives the two-hot back
    torch.testing.assert_close(back, x, atol=1e-3 * (1 + support.max), rtol=1e-4)
    # the expectation is taken in h-space: two-hot halves of two bins decode to h^-1 of their midpoint
    bins = support.bins()
    half = torch.zeros(support.num_bins)
    half[0] = half[1] = 0.5
    torch.testing.assert_close(support_to_scalar(half.log(), support), h_inverse((bins[0] + bins[1]) / 2))


def test_support_clips_out_of_range():
    s = Support(-2, 2, 51)
    target = scalar_to_support(torch.tensor([-50.0, 50.0]), s)
    assert target[0, 0] == 1 and target[1, -1] == 1


# ---------------------------------------------------------------- continuous policy

def test_gaussian_params_bounds():
    x = torch.cat([torch.full((1, 4), -1e4), torch.full((1, 4), 1e4), torch.zeros(1, 4)])
    mu, sigma = gaussian_params(x)
    assert (sigma >= 0.1).all() and (mu.abs() <= 5).all()
    torch.testing.assert_close(sigma[0], torch.full((2,), 0.1))
    torch.testing.assert_close(sigma[2], torch.full((2,), math.log1p(math.e) + 0.1))  # softplus(1) + 0.1


def test_squashed_log_prob_matches_torch_distributions():
    torch.manual_seed(7)
    mu, sigma = torch.randn(5, 3), torch.rand(5, 3) + 0.1
    dist = torch.distributions.TransformedDistribution(torch.distributions.Normal(mu, sigma),
                                                       [torch.distributions.TanhTransform()])
    action = torch.rand(5, 3) * 1.9 - 0.95
    expected = dist.log_prob(action).sum(-1)
    torch.testing.assert_close(squashed_normal_log_prob(mu, sigma, action), expected, atol=1e-4, rtol=1e-4)


def test_squashed_sampling_and_entropy():
    g = torch.Generator().manual_seed(8)
    mu, sigma = torch.tensor([[0.5, -2.0]]), torch.tensor([[0.3, 1.0]])
    a = squashed_normal_sample(mu, sigma, 20000, generator=g)
    assert a.shape == (1, 20000, 2) and (a.abs() < 1).all()
    torch.testing.assert_close(torch.atanh(a[0].clamp(-1 + 1e-6, 1 - 1e-6)).mean(0), mu[0], atol=0.03, rtol=0)
    # entropy of tanh(u) = H(N(mu, sigma)) + E[log(1 - tanh(u)^2)]; the expectation by quadrature
    m, sd = 0.5, 1.0
    u = torch.linspace(m - 10 * sd, m + 10 * sd, 200001, dtype=torch.float64)
    density = torch.exp(-0.5 * ((u - m) / sd) ** 2) / (sd * math.sqrt(2 * math.pi))
    reference = 0.5 * math.log(2 * math.pi * math.e * sd**2) + torch.trapezoid(density * torch.log1p(-torch.tanh(u) ** 2), u)
    ent = squashed_normal_entropy(torch.tensor([[m]]), torch.tensor([[sd]]), num_samples=20000, generator=g)
    assert abs(ent.item() - reference.item()) < 0.03, (ent, reference)
    # the log-prob used by the estimate agrees with squashed_normal_log_prob on the sampled actions
    lp = squashed_normal_log_prob(mu[:, None], sigma[:, None], a[:, :5])
    dist = torch.distributions.TransformedDistribution(torch.distributions.Normal(mu[:, None], sigma[:, None]),
                                                       [torch.distributions.TanhTransform()])
    torch.testing.assert_close(lp, dist.log_prob(a[:, :5]).sum(-1), atol=1e-3, rtol=1e-4)


# ---------------------------------------------------------------- errors

def test_nonfinite_slots_raise():
    net = ObjectZeroNet(oz_config(3))
    for bad in (float("nan"), float("inf")):
        slots = torch.randn(2, 3, D)
        slots[1, 2, 5] = bad
        with pytest.raises(ValueError, match="NaN"):
            net.initial_inference(slots)
        with pytest.raises(ValueError, match="NaN"):
            net.recurrent_inference(slots, torch.tensor([0, 1]))


def test_bad_inputs_raise():
    net = ObjectZeroNet(oz_config(3))
    with pytest.raises(ValueError, match="num_slots"):
        net.initial_inference(torch.randn(2, 4, D))
    with pytest.raises(ValueError, match="out of range"):
        net.recurrent_inference(torch.randn(2, 3, D), torch.tensor([0, 5]))
    with pytest.raises(ValueError, match="integer"):
        net.recurrent_inference(torch.randn(2, 3, D), torch.tensor([0.0, 1.0]))
    with pytest.raises(ValueError, match="exactly one"):
        NetConfig(num_actions=4, action_dim=2)
    with pytest.raises(ValueError, match="exactly one"):
        NetConfig()
    mono = MonolithicNet(NetConfig(arch="monolithic", num_actions=4))
    with pytest.raises(ValueError, match="uint8"):
        mono.initial_inference(torch.rand(2, 64, 64, 3))


def test_config_round_trips_through_plain_dict():
    cfg = oz_config(4, continuous=True, edges="knn", value_support=Support(-10, 10, 21))
    net = make_net(cfg)
    again = make_net(cfg.to_dict())
    assert again.config == cfg and isinstance(again, ObjectZeroNet)
    again.load_state_dict(net.state_dict())


def test_a_saved_config_with_fields_since_removed_loads_only_where_they_build_todays_net():
    today = oz_config(4, continuous=True)
    same = {**today.to_dict(), "residual_dynamics": False, "head_width": None}  # as earlier versions saved them
    assert NetConfig.from_dict(same) == today and make_net(same).value_head.out.in_features == D
    with pytest.raises(ValueError, match="residual_dynamics=True.*no longer builds"):
        make_net({**today.to_dict(), "residual_dynamics": True})
    with pytest.raises(ValueError, match="head_width=48"):
        make_net({**today.to_dict(), "head_width": 48})


# ---------------------------------------------------------------- learning signal

def test_value_head_fits_targets():
    """Cross-entropy on two-hot targets moves the decoded value to the target (support pipeline sign check)."""
    torch.manual_seed(9)
    cfg = NetConfig(num_slots=3, slot_dim=D, hidden=H, num_actions=2)  # zero-init heads, as in training
    net = ObjectZeroNet(cfg)
    slots, targets = torch.randn(16, 3, D), torch.linspace(-20, 40, 16)
    opt = torch.optim.Adam(net.value_head.parameters(), lr=1e-2)
    for _ in range(60):
        logits = net.value_head(slots)
        loss = -(scalar_to_support(targets, cfg.value_support) * F.log_softmax(logits, -1)).sum(-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    err = (net.initial_inference(slots).value - targets).abs().mean()
    assert err < 1.0, err


def test_objectzero_consistency_is_mse():
    net = ObjectZeroNet(oz_config(3))
    a, b = torch.randn(4, 3, D, requires_grad=True), torch.randn(4, 3, D, requires_grad=True)
    loss = net.consistency_loss(a, b)
    torch.testing.assert_close(loss, ((a - b) ** 2).mean((1, 2)))
    assert torch.all(net.consistency_loss(a, a) == 0)
    loss.sum().backward()
    assert b.grad is None and a.grad is not None  # the target is the encoder's: no gradient


# ---------------------------------------------------------------- monolithic EZ-V2 baseline

@pytest.mark.parametrize("continuous", [False, True])
def test_monolithic_shapes_and_modes(continuous):
    torch.manual_seed(10)
    act = dict(action_dim=2) if continuous else dict(num_actions=16)
    cfg = NetConfig(arch="monolithic", channels=16, proj_hidden=32, proj_out=32, pred_hidden=16, **act)
    net = make_net(cfg)
    assert isinstance(net, MonolithicNet)
    obs = torch.randint(0, 256, (7, 64, 64, 3), dtype=torch.uint8)
    root = net.initial_inference(obs)  # train mode (BatchNorm with batch statistics)
    check_output(root, cfg, 7, (16, 4, 4), root=True)
    check_output(net.recurrent_inference(root.state, random_action(cfg, 7)), cfg, 7, (16, 4, 4), root=False)
    net.eval()  # acting: batch of one uses the running statistics
    root = net.initial_inference(obs[:1])
    check_output(net.recurrent_inference(root.state, random_action(cfg, 1)), cfg, 1, (16, 4, 4), root=False)
    a0 = torch.zeros(1, 2) if continuous else torch.zeros(1, dtype=torch.long)
    a1 = torch.ones(1, 2) * 0.9 if continuous else torch.full((1,), 9)
    assert (net.dynamics(root.state, a0) - net.dynamics(root.state, a1)).abs().max() > 1e-4


def test_negative_cosine():
    x = torch.randn(5, 8)
    torch.testing.assert_close(negative_cosine(x, x), -torch.ones(5))
    torch.testing.assert_close(negative_cosine(x, -3 * x), torch.ones(5))
    torch.testing.assert_close(negative_cosine(x, 2 * x), -torch.ones(5))  # scale-free


def test_monolithic_consistency_loss():
    torch.manual_seed(11)
    net = MonolithicNet(NetConfig(arch="monolithic", num_actions=3, channels=16, proj_hidden=32, proj_out=32,
                                  pred_hidden=16))
    pred, target = torch.randn(6, 16, 4, 4, requires_grad=True), torch.randn(6, 16, 4, 4, requires_grad=True)
    loss = net.consistency_loss(pred, target)
    assert loss.shape == (6,) and (loss >= -1 - 1e-5).all() and (loss <= 1 + 1e-5).all()
    loss.sum().backward()
    assert target.grad is None and pred.grad is not None  # stop-gradient on the target branch
    assert net.prediction[0].weight.grad is not None


@pytest.mark.parametrize("arch", ["objectzero", "monolithic"])
def test_untrained_continuous_value_starts_at_zero(arch):
    # zero_init_value (default): an untrained head must not hand the first TD targets a made-up value
    net = make_net(NetConfig(arch=arch, action_dim=3)).eval()
    x = torch.rand(4, 6, 64) if arch == "objectzero" else torch.randint(0, 255, (4, 64, 64, 3), dtype=torch.uint8)
    assert torch.allclose(net.initial_inference(x).value, torch.zeros(4), atol=1e-5)
    net = make_net(NetConfig(arch=arch, action_dim=3, zero_init_value=False)).eval()
    assert net.initial_inference(x).value.abs().max() > 1e-3  # EZ-V2's continuous init


@pytest.mark.parametrize("arch", ["objectzero", "monolithic"])
def test_untrained_continuous_policy_spreads_its_actions_even_without_zero_init_heads(arch):
    """zero_init_policy (default): with the other heads random (zero_init_heads off), slots of a large norm still
    give mu = 0, so the first episodes' actions spread over [-1, 1] instead of sitting at a joint limit."""
    x = 3 * torch.randn(64, 10, 64) if arch == "objectzero" else torch.randint(0, 255, (64, 64, 64, 3), dtype=torch.uint8)

    def actions(**kw):
        net = make_net(NetConfig(arch=arch, action_dim=3, num_slots=10, zero_init_heads=False, **kw)).eval()
        with torch.no_grad():
            mu, sigma = net.initial_inference(x).policy
        return mu, squashed_normal_sample(mu, sigma, 8, generator=torch.Generator().manual_seed(0))

    mu, a = actions()
    assert torch.equal(mu, torch.zeros_like(mu)) and a.abs().mean() < 0.7 and a.std() > 0.3
    mu, _ = actions(zero_init_policy=False)
    assert mu.abs().max() > 1e-3                                   # the flag is what zeroed it


@pytest.mark.parametrize("arch", ["objectzero", "monolithic"])
def test_initial_value_is_initial_inference_s_value(arch):
    """The TD bootstrap reads v(s) through initial_value, which skips the policy head: the same numbers."""
    net = make_net(NetConfig(arch=arch, action_dim=3, zero_init_heads=False, zero_init_value=False)).eval()
    x = torch.rand(5, 6, 64) if arch == "objectzero" else torch.randint(0, 255, (5, 64, 64, 3), dtype=torch.uint8)
    with torch.no_grad():
        v = net.initial_value(x)
        assert v.abs().max() > 1e-3
        torch.testing.assert_close(v, net.initial_inference(x).value)
