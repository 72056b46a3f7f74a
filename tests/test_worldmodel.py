"""worldmodel.py: C-SWM's Hits@1 / MRR on hand-built latents, held-out trajectories that replay, and the
net-only export that loads back to the same network."""

import dataclasses

import pytest
import torch

from minizero import gnn, train, worldmodel
from minizero.envs import make_env
from minizero.selfplay import Observer


def test_rank_metrics_on_hand_built_latents():
    target = torch.tensor([[0.0], [1.0], [3.0], [7.0]])  # [N, D]
    assert worldmodel.rank_metrics(target.clone(), target) == (1.0, 1.0)
    # prediction i lands on target i + 1: the true targets of rows 0-2 rank second, row 3's (7 from 0) last
    hits, mrr = worldmodel.rank_metrics(target[[1, 2, 3, 0]], target)
    assert hits == 0.0 and mrr == pytest.approx((3 * 1 / 2 + 1 / 4) / 4)
    # a collapsed latent space: every distance ties, so every rank is N (not 1 as with a stable sort)
    hits, mrr = worldmodel.rank_metrics(torch.zeros(4, 3), torch.zeros(4, 3))
    assert hits == 0.0 and mrr == pytest.approx(0.25)
    with pytest.raises(ValueError, match="N >= 2"):
        worldmodel.rank_metrics(torch.zeros(1, 3), torch.zeros(1, 3))


def test_rank_metrics_is_invariant_to_the_order_of_samples():
    torch.manual_seed(0)
    target = torch.randn(20, 5, 4)
    pred = target + 0.5 * torch.randn_like(target)
    perm = torch.randperm(20)
    assert worldmodel.rank_metrics(pred[perm], target[perm]) == pytest.approx(worldmodel.rank_metrics(pred, target))


def test_held_out_trajectories_replay_in_a_fresh_env():
    cfg = train.validate(train.Config(env="Shapes2D", slots="oracle", max_episode_steps=8, device="cpu"))
    Z, A, lengths = worldmodel.collect(cfg, Observer(cfg, torch.device("cpu")), episodes=2, seed=123)
    assert Z.shape[:2] == (2, max(lengths) + 1) and A.shape[:2] == (2, max(lengths)) and lengths == [8, 8]
    env = make_env("Shapes2D", max_steps=8)
    obs, info = env.reset(seed=124)  # episode 1
    obs_t = Observer(cfg, torch.device("cpu"))
    for t in range(lengths[1]):
        torch.testing.assert_close(obs_t(obs[None], info["segmentation"][None])[0], Z[1, t])
        obs, _, term, trunc, info = env.step(int(A[1, t]))
    torch.testing.assert_close(obs_t(obs[None], info["segmentation"][None])[0], Z[1, lengths[1]])


def test_unroll_metrics_and_export_round_trip(tmp_path):
    cfg = train.validate(train.Config(env="Shapes2D", slots="oracle", max_episode_steps=12, hidden=16, device="cpu"))
    observer = Observer(cfg, torch.device("cpu"))
    torch.manual_seed(0)
    net = gnn.make_net(train.net_config(cfg, make_env("Shapes2D"), observer)).eval()
    Z, A, lengths = worldmodel.collect(cfg, observer, episodes=3)
    rows = worldmodel.unroll_metrics(net, Z, A, lengths, steps=(1, 3), stride=2)
    assert [r["k"] for r in rows] == [1, 3] and all(r["starts"] == 3 * 5 for r in rows)  # t = 0, 2, ..., 8
    for r in rows:
        assert 0 <= r["hits1"] <= r["mrr"] <= 1 and 0 <= r["copy_hits1"] <= r["copy_mrr"] <= 1 and r["mse"] >= 0
    # export -> load_net gives the same network, without the replay
    ck = {"format": "minizero.train/1", "config": vars(cfg), "net_config": net.config.to_dict(),
          "net": net.state_dict(), "counters": {"env_steps": 5}}
    torch.save(ck, tmp_path / "checkpoint.pt")
    worldmodel.export(str(tmp_path / "checkpoint.pt"), str(tmp_path / "net.pt"))
    net2, cfg2, counters = worldmodel.load_net(str(tmp_path / "net.pt"))
    assert counters == {"env_steps": 5} and cfg2.env == "Shapes2D"
    assert worldmodel.unroll_metrics(net2, Z, A, lengths, steps=(1, 3), stride=2) == rows
    # a checkpoint of an earlier version, with a setting since removed and without one added since, still loads
    old = dict(ck, config={**{k: v for k, v in vars(cfg).items() if k != "eval_noise"}, "priority_reward": 1.0})
    torch.save(old, tmp_path / "old.pt")
    assert worldmodel.load_net(str(tmp_path / "old.pt"))[1].eval_noise == train.Config().eval_noise
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="corrupt"):
        worldmodel.load_net(str(tmp_path / "bad.pt"))
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        worldmodel.load_net(str(tmp_path / "missing.pt"))


def test_a_dynamics_that_changes_nothing_scores_exactly_nothing_moves():
    cfg = train.validate(train.Config(env="Shapes2D", slots="oracle", max_episode_steps=12, hidden=16, device="cpu"))
    observer = Observer(cfg, torch.device("cpu"))
    net = gnn.make_net(train.net_config(cfg, make_env("Shapes2D"), observer)).eval()
    net.dynamics = lambda state, action: state  # s^ = s: every unroll stays put
    Z, A, lengths = worldmodel.collect(cfg, observer, episodes=3)
    for r in worldmodel.unroll_metrics(net, Z, A, lengths, steps=(1, 4), stride=2):
        assert (r["hits1"], r["mrr"], r["mse"]) == (r["copy_hits1"], r["copy_mrr"], r["copy_mse"])
        assert r["copy_mse"] > 0  # the episodes did move, so the comparison is not between zeros


def test_a_saved_config_from_before_frame_stack_reads_one_frame_as_its_run_did():
    saved = dataclasses.asdict(train.Config(env="Shapes2D"))
    del saved["frame_stack"]  # written before the setting existed: every run read one frame
    assert train.saved_config(saved).frame_stack == 1
    assert train.saved_config({**saved, "frame_stack": 3}).frame_stack == 3
