"""Targets (paper eq. 2-3) pinned on hand-built trajectories."""
import torch

from minizero.targets import (mixed_value_target, n_step_td_target, priority_weights,
                              td_targets_for_unroll, unroll_rows, use_td_mask)

G = 0.9


def _episode(rewards, terminated):
    """One episode as buffer rows: len(rewards) transitions plus a final row (reward 0)."""
    r = torch.tensor(list(rewards) + [0.0])
    end = torch.full((len(r),), len(r) - 1)
    return r, end, torch.tensor([float(terminated)])


def test_unroll_rows_clamp_and_mask():
    rows, mask = unroll_rows(torch.tensor([0, 3]), torch.tensor([4, 4]), num_unroll=3)
    assert rows.tolist() == [[0, 1, 2, 3], [3, 4, 4, 4]]
    assert mask.tolist() == [[1, 1, 1, 1], [1, 1, 0, 0]]


def test_n_step_td_target_full_horizon():
    r = torch.tensor([[1.0, 2.0, 3.0]])
    z = n_step_td_target(r, torch.ones(1, 3), torch.tensor([10.0]), torch.ones(1), G)
    assert torch.allclose(z, torch.tensor([1 + G * 2 + G**2 * 3 + G**3 * 10]))


def test_td_target_stops_at_termination():
    # rewards 0, 0, 1 then terminated: from row 1 with l = 5 the target is 0 + G*1, no bootstrap.
    r, end, term = _episode([0.0, 0.0, 1.0], terminated=True)
    values = torch.full((4,), 100.0)  # any bootstrap would show up as a huge number
    z = td_targets_for_unroll(torch.tensor([[1]]), end[:1], term, r, lambda rows: values[rows], 5, G)
    assert torch.allclose(z, torch.tensor([[G * 1.0]]))


def test_td_target_bootstraps_after_truncation():
    # Time-limit truncation: the final observation (row 3) is still bootstrapped.
    r, end, term = _episode([0.5, 0.5, 0.5], terminated=False)
    values = torch.tensor([0.0, 0.0, 0.0, 7.0])
    z = td_targets_for_unroll(torch.tensor([[2]]), end[:1], term, r, lambda rows: values[rows], 5, G)
    assert torch.allclose(z, torch.tensor([[0.5 + G * 7.0]]))


def test_td_target_inside_episode_bootstraps_l_steps_ahead():
    r, end, term = _episode([1.0] * 10, terminated=True)
    values = torch.arange(11, dtype=torch.float32)
    z = td_targets_for_unroll(torch.tensor([[0, 1]]), end[:1], term, r, lambda rows: values[rows], 5, G)
    expect = [sum(G**i for i in range(5)) + G**5 * v for v in (5.0, 6.0)]
    assert torch.allclose(z, torch.tensor([expect]))


def test_final_row_of_terminated_episode_has_zero_target():
    r, end, term = _episode([1.0, 1.0], terminated=True)
    z = td_targets_for_unroll(torch.tensor([[2]]), end[:1], term, r, lambda rows: torch.full(rows.shape, 5.0), 5, G)
    assert z.item() == 0.0


def test_use_td_mask_rules():
    idx = torch.tensor([0, 50, 90, 99])
    # before T1 every sample uses TD
    assert use_td_mask(10, idx, 100, start_mix_step=100, fresh_threshold=20).all()
    # after T1 only the freshest (index > |D| - T2) do
    assert use_td_mask(200, idx, 100, start_mix_step=100, fresh_threshold=20).tolist() == [False, False, True, True]


def test_mixed_value_target_selects_per_sample():
    td = torch.tensor([[1.0, 1.0], [2.0, 2.0]])
    sv = torch.tensor([[9.0, 9.0], [8.0, 8.0]])
    z = mixed_value_target(td, sv, torch.tensor([True, False]))
    assert z.tolist() == [[1.0, 1.0], [8.0, 8.0]]


def test_priority_weights_favour_rare_samples_and_clip():
    pr = torch.tensor([1.0, 1.0, 1.0, 100.0])
    w = priority_weights(pr, torch.tensor([0, 3]), alpha=1.0, beta=1.0)
    assert w[0] == 1.0 and w[1] == 0.1  # the often-sampled item is down-weighted, clipped at 0.1
    w = priority_weights(torch.ones(4), torch.tensor([0, 1]), alpha=0.6, beta=0.4)
    assert torch.allclose(w, torch.ones(2))


def _replay_with_episodes(lengths, terminated):
    from minizero.targets import Replay
    rb = Replay((2,), torch.float32, (), torch.long, 3, (0,))
    for T, term in zip(lengths, terminated):
        ep = {"obs": [torch.full((2,), float(t)) for t in range(T + 1)], "action": [torch.tensor(1)] * T,
              "reward": [1.0] * T, "policy": [torch.ones(3) / 3] * T, "candidates": [torch.zeros(0)] * T,
              "root_value": [0.5] * T}
        rb.add_episode(ep, term)
    return rb


def test_replay_lays_out_episodes_with_a_final_row():
    rb = _replay_with_episodes([3, 2], [True, False])
    d = rb.data
    assert rb.size == 4 + 3
    assert d["episode_end"][:rb.size].tolist() == [3, 3, 3, 3, 6, 6, 6]
    assert d["terminated"][:rb.size].tolist() == [True] * 4 + [False] * 3
    assert d["reward"][:rb.size].tolist() == [1, 1, 1, 0, 1, 1, 0]  # final rows carry no reward
    assert d["obs"][3].tolist() == [3.0, 3.0]  # the final observation of episode 0


def test_replay_never_samples_a_final_row_and_grows():
    rb = _replay_with_episodes([5] * 300, [True] * 300)  # 1800 rows: past the initial capacity of 1024
    idx, w = rb.sample(4096, 0.6, 0.4, torch.Generator().manual_seed(0))
    assert rb.size == 1800 and (idx != rb.data["episode_end"][idx]).all()
    assert ((w >= 0.1) & (w <= 1.0)).all()
    sd = rb.state_dict()
    rb2 = _replay_with_episodes([], [])
    rb2.load_state_dict(sd)
    assert rb2.size == 1800 and torch.equal(rb2.data["obs"][:1800], rb.data["obs"][:1800])
