"""World-model quality, beyond the paper: how far ahead does the learned dynamics see?

C-SWM's ranking metrics (Kipf et al. 2020, §4.2). From the encoded state z_t of a held-out random-policy
trajectory, unroll the learned dynamics k steps with the actions actually taken, and rank the prediction
z^_{t+k} among the encoded states z_{t+k} of every held-out start at the same depth by Euclidean distance:

    Hits@1 = mean_i [rank_i == 1],    MRR = mean_i 1 / rank_i,    rank_i = #{j : d(z^_i, z_j) <= d(z^_i, z_i)}

(ties count against the prediction, unlike C-SWM's stable sort, so a collapsed latent space scores 1/N, not 1)
beside the prediction error mean (z^_{t+k} - z_{t+k})^2 and the same three numbers for "nothing moves"
(z^_{t+k} = z_t). Each agent is measured in its own latent space: ObjectZero in slots (the frozen encoder's, or
ground-truth ones with --slots oracle), EZ-V2 in its monolithic CNN state, so the numbers compare how well each
model predicts its own state, not which space is easier. Learned slots keep their order within an episode
(slots.SlotsExtractor), not always across episodes: a prediction is ranked against other episodes' states in
whatever order their slots came out, as C-SWM's latent ranking does.

    python minizero/worldmodel.py runs/ObjectReaching_objectzero_s0/checkpoint.pt runs/ObjectReaching_ez-v2_s0/checkpoint.pt
    python minizero/worldmodel.py runs/ObjectReaching_objectzero_s0/checkpoint.pt --episodes 16 --steps 1 5 10
    python minizero/worldmodel.py runs/ObjectReaching_objectzero_s0/checkpoint.pt --export runs/objectzero_net.pt
Checkpoints: a train.py checkpoint, or the net-only file `export` writes (small enough to commit).
"""
from __future__ import annotations

import argparse

import numpy as np
import torch

from minizero import gnn
from minizero.common import atomic_torch_save, configure_cpu
from minizero.selfplay import Observer, make_envs

NET_FORMAT = "minizero.net/1"


# ----------------------------------------------------------------------------------------------
# The metrics: pure functions on tensors.
# ----------------------------------------------------------------------------------------------
def rank_metrics(pred: torch.Tensor, target: torch.Tensor) -> tuple[float, float]:
    """Hits@1 and MRR of pred [N, ...] against target [N, ...], row i's true target being target[i]."""
    if pred.shape != target.shape or len(pred) < 2:
        raise ValueError(f"rank_metrics: pred and target must both be [N, ...] with N >= 2, got "
                         f"{tuple(pred.shape)} and {tuple(target.shape)}")
    d = torch.cdist(pred.flatten(1).double(), target.flatten(1).double())  # [N, N]
    # Ties count against the prediction: a collapsed encoder (every state the same) ranks last, not first.
    rank = (d <= d.diagonal()[:, None]).sum(1)                             # [N], itself included
    return float((rank == 1).double().mean()), float((1.0 / rank).mean())


@torch.no_grad()
def unroll_metrics(net, Z: torch.Tensor, A: torch.Tensor, lengths, steps=(1, 5, 10), stride: int = 5) -> list[dict]:
    """Per depth k in steps: Hits@1, MRR and MSE of the k-step unroll, and of "nothing moves".

    Z [E, T+1, ...]: what the net reads at every step of E held-out episodes (slots or images); A [E, T, ...] the
    actions taken; lengths [E] the actions in each episode. Starts are every `stride`-th step with max(steps)
    real steps ahead, the same starts at every depth.
    """
    net.eval()
    kmax = max(steps)
    starts = [(e, t) for e in range(len(Z)) for t in range(0, int(lengths[e]) - kmax + 1, stride)]
    if len(starts) < 2:
        raise ValueError(f"unroll_metrics: need 2+ starts with {kmax} steps ahead; collect longer or more episodes")
    e, t = torch.tensor(starts).T                                          # [N] each
    z0 = net.initial_inference(Z[e, t]).state                              # [N, ...] latent of the start
    state, rows = z0, []
    for k in range(1, kmax + 1):
        state = net.recurrent_inference(state, A[e, t + k - 1]).state
        if k in steps:
            true = net.initial_inference(Z[e, t + k]).state                # encoded z_{t+k}
            hits, mrr = rank_metrics(state, true)
            copy_hits, copy_mrr = rank_metrics(z0, true)
            rows.append({"k": k, "starts": len(starts), "hits1": hits, "mrr": mrr,
                         "mse": float(((state - true) ** 2).mean()), "copy_hits1": copy_hits,
                         "copy_mrr": copy_mrr, "copy_mse": float(((z0 - true) ** 2).mean())})
    return rows


# ----------------------------------------------------------------------------------------------
# Held-out trajectories and checkpoints (plumbing).
# ----------------------------------------------------------------------------------------------
@torch.no_grad()
def collect(cfg, observer: Observer, episodes: int, seed: int = 20_000):
    """Random-policy episodes (seeds seed + i, apart from training's and evaluation's 10_000 + i), run in
    lockstep and read through `observer`: Z [E, T+1, ...], A [E, T, ...], lengths [E] (actions per episode)."""
    envs = make_envs(cfg, episodes)
    first = [env.reset(seed=seed + i) for i, env in enumerate(envs)]
    for i, env in enumerate(envs):
        env.action_space.seed(seed + i)
    obs, aux = np.stack([o for o, _ in first]), np.stack([observer.aux(info) for _, info in first])
    observer.reset()
    alive, lengths, Z, A = [True] * episodes, [0] * episodes, [], []
    while any(alive):
        Z.append(observer(obs, aux).cpu())
        acts = [env.action_space.sample() for env in envs]
        for i, env in enumerate(envs):
            if alive[i]:
                obs[i], _, term, trunc, info = env.step(acts[i])
                aux[i] = observer.aux(info)
                lengths[i] += 1
                alive[i] = not (term or trunc)
        A.append(torch.as_tensor(np.stack(acts)))
    Z.append(observer(obs, aux).cpu())
    return torch.stack(Z, 1), torch.stack(A, 1), lengths  # steps past an episode's end are never read


def export(train_checkpoint: str, out: str, slots_checkpoint: str = ""):
    """Write the net-only file of a train.py checkpoint (no replay, no optimizer): small enough to commit.
    slots_checkpoint: where the frozen extractor it was trained with now lives (e.g. its copy in data/slots)."""
    from minizero.train import load_checkpoint

    ck = load_checkpoint(train_checkpoint)
    config = dict(ck["config"], **({"slots_checkpoint": slots_checkpoint} if slots_checkpoint else {}))
    atomic_torch_save({"format": NET_FORMAT, "config": config, "net_config": ck["net_config"],
                       "net": ck["net"], "counters": ck["counters"]}, out)


def load_net(path: str, device: str = "cpu"):
    """A train.py checkpoint or an exported net -> (net, train Config, counters)."""
    from minizero.train import TRAIN_FORMAT, load_checkpoint, saved_config

    ck = load_checkpoint(path, formats=(TRAIN_FORMAT, NET_FORMAT))
    net = gnn.make_net(ck["net_config"]).to(device)
    net.load_state_dict(ck["net"])
    return net.eval(), saved_config(ck["config"]), ck["counters"]


def evaluate_checkpoint(path: str, episodes: int = 16, steps=(1, 5, 10), stride: int = 5, seed: int = 20_000,
                        slots_checkpoint: str = "") -> tuple[list[dict], dict]:
    """unroll_metrics of a checkpoint on fresh held-out episodes, and the checkpoint's counters."""
    net, cfg, counters = load_net(path)
    if slots_checkpoint:
        cfg.slots_checkpoint = slots_checkpoint
    Z, A, lengths = collect(cfg, Observer(cfg, torch.device("cpu")), episodes, seed)
    return unroll_metrics(net, Z, A, lengths, steps, stride), counters


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("checkpoints", nargs="+", help="train.py checkpoints or exported nets")
    p.add_argument("--episodes", type=int, default=16, help="held-out random-policy episodes")
    p.add_argument("--steps", type=int, nargs="+", default=[1, 5, 10], help="unroll depths k")
    p.add_argument("--stride", type=int, default=5, help="a start every stride-th step of an episode")
    p.add_argument("--export", default="", help="write the first checkpoint's net-only file here and exit")
    p.add_argument("--slots-checkpoint", default="", help="with --export: the extractor's path to record")
    a = p.parse_args(argv)
    configure_cpu(1)
    if a.export:
        export(a.checkpoints[0], a.export, a.slots_checkpoint)
        print(f"wrote {a.export}")
        return
    print("| checkpoint | env steps | k | starts | Hits@1 | MRR | MSE | nothing moves: Hits@1 | MRR | MSE |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for path in a.checkpoints:
        rows, counters = evaluate_checkpoint(path, a.episodes, a.steps, a.stride)
        for r in rows:
            print(f"| {path} | {counters['env_steps']} | {r['k']} | {r['starts']} | {r['hits1']:.3f} | {r['mrr']:.3f} | "
                  f"{r['mse']:.4f} | {r['copy_hits1']:.3f} | {r['copy_mrr']:.3f} | {r['copy_mse']:.4f} |", flush=True)


if __name__ == "__main__":
    main()
