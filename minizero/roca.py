"""ROCA baseline of the paper's Fig. 2 (§6): soft actor-critic on the same frozen slots, with an object-centric world
model inside its critic (Ugadiarov et al., "Relational Object-Centric Actor-Critic", arXiv 2310.17178).

The critic is not a Q-network: Q(s, a) is made from a GNN transition model T and a GNN reward model R over slots
and a GNN state value V of the predicted next slots, and actor and value are GNNs over slots too (gnn.py's GNN and
GNNHead, so every part is invariant / equivariant to slot order as ObjectZero's are):

    Q(s, a) = R(s, a) + gamma * c(s, a) * V(T(s, a))          c = 1 - P(the step ends the episode), from R's head
    L_model = |T(s, a) - s'|^2 + (R(s, a) - r)^2 + BCE(c, 1 - d)               on replayed transitions (s, a, r, d, s')
    L_V     = sum_i (V_i(s) - y)^2,   y = min_i Q_i^target(s, a~) - alpha log pi(a~|s),   a~ ~ pi(.|s)
    L_pi    = E[alpha log pi(a~|s) - min_i Q_i(s, a~)]          reparameterised through T, R and V (only pi steps)

Q_i uses V_i of the twin values (SAC's clipped double estimate), Q^target their Polyak-averaged copies (tau 0.001).
The termination output is ours: Object Reaching ends at a touch, and a model that does not know it would bootstrap
past the episode's end. T predicts the newest frame of stacked slots, as ObjectZero's dynamics does.

Defaults are the SAC settings of ROCA's authors' code (a fixed temperature alpha = 1e-3, lr 1e-4, gamma 0.95,
tau 0.001, 1000 random warm-up steps, one update per step of 4 envs: 0.25 updates per env step) with ObjectZero's CPU
sizes where a budget is involved (batch 64 instead of 256, hidden 128, two stacked frames). The temperature is fixed,
not tuned toward a target entropy as in SAC: on a task whose episode ends at the first touch, a tuned temperature
that is still large after a few thousand updates makes staying in the episode (and collecting its entropy bonus)
worth more than the touch. The slots and their start rule are ObjectZero's (selfplay.Observer), the evaluation is
train.py's (30 episodes, the mean action), the CSV is train.py's (loss_consistency = the transition loss), and a run
stops, saves and resumes as train.py's does.

Run: python minizero/roca.py --env ObjectReaching --eval-interval 5000 --seed 0
     python minizero/roca.py ... --resume          (continue a stopped run: the same flags, --env-steps may grow)
"""
from __future__ import annotations

import copy
import dataclasses
import os
import random
import signal
import sys
import time
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from minizero.common import (ABOVE_0, AT_LEAST_1, SHARE, SHARED_RANGES, Range, StartError, atomic_torch_save,
                             check_device, check_ranges, check_resume_config, check_run_dir, configure_cpu,
                             pick_device, prepare_run_dir, run_command, signal_of, signals_held, stop_if_signalled)
from minizero.config import SHIPPED_SLOTS
from minizero.gnn import GNN, GNNHead
from minizero.selfplay import Observer, evaluation_episodes, make_envs
from minizero.supports import _log_prob_pre_tanh, gaussian_params
from minizero.train import check_slots, load_checkpoint, write_csv


@dataclass
class Config:
    """ROCA: SAC with a slot world model in its critic. Defaults: ROCA's authors' SAC settings, ObjectZero's CPU
    sizes."""

    env: str = "ObjectReaching"
    """ObjectReaching | BlockLifting (continuous actions; envs.py)."""
    seed: int = 0
    """Seeds torch, numpy, python and the envs."""
    device: str = "auto"
    """auto (CUDA when present) | cpu | cuda."""
    run_dir: str = ""
    """Where progress.csv and checkpoint.pt go; default runs/<env>_roca_s<seed>."""
    resume: bool = False
    """Continue from <run_dir>/checkpoint.pt (nets, optimizers, replay, counters, RNG, CSV rows)."""
    overwrite: bool = False
    """Start afresh in a run_dir that holds a run, deleting its checkpoint.pt and progress.csv first."""
    slots_checkpoint: str = ""
    """Frozen slots extractor; default: the env's entry in config.py's SHIPPED_SLOTS (ObjectZero's slots)."""
    frame_stack: int = 2
    """Slots of the last n frames side by side (ObjectZero's CPU preset: 2)."""
    env_steps: int = 30_000
    """Total env steps (summed over envs)."""
    num_envs: int = 4
    """Envs stepped together."""
    hidden: int = 128
    """Hidden width of every GNN."""
    batch_size: int = 64
    """Replayed transitions per update."""
    lr: float = 1e-4
    """Adam learning rate of model, values and actor."""
    gamma: float = 0.95
    """Discount per env step."""
    tau: float = 0.001
    """Polyak rate of the target values."""
    ent_coef: float = 1e-3
    """SAC's temperature alpha, fixed: the weight of the entropy bonus in the value target and the actor's loss."""
    replay_ratio: float = 0.25
    """Updates per env step (one per step of the 4 envs)."""
    start_training: int = 1000
    """Uniform random env steps before the first update."""
    max_grad_norm: float = 10.0
    """Gradient-norm clip of each optimizer."""
    eval_interval: int = 5000
    """Env steps between evaluations."""
    eval_episodes: int = 30
    """Episodes per evaluation (paper Fig. 2: 30)."""
    checkpoint_interval: int = 5000
    """Env steps between checkpoints."""
    max_episode_steps: int = 0
    """Episode time limit; 0 = the env's own."""
    threads: int = 1
    """torch CPU threads; 0 = torch's default."""

    agent = "objectzero"  # what selfplay.Observer reads: the frozen slots, not images
    slots = "learned"


RANGES = {**SHARED_RANGES, "frame_stack": (AT_LEAST_1, "frames of slots side by side"),
          "num_envs": (AT_LEAST_1, "envs stepped together"), "hidden": (AT_LEAST_1, "the GNNs' width"),
          "batch_size": (AT_LEAST_1, "transitions per update"), "gamma": (Range(0, 1, lo_open=True), "the discount"),
          "tau": (SHARE, "the Polyak rate"), "ent_coef": (Range(0), "the temperature"),
          "replay_ratio": (ABOVE_0, "updates per env step"), "start_training": (Range(0), "random warm-up steps"),
          "checkpoint_interval": (AT_LEAST_1, "env steps between checkpoints")}
RESUME_MAY_CHANGE = {"resume", "run_dir", "env_steps", "eval_episodes", "eval_interval", "checkpoint_interval",
                     "threads", "device", "overwrite"}
FORMAT = "minizero.roca/2"


def validate(cfg: Config) -> Config:
    """Refuse a setting the run cannot use, naming the flag and the fix; fill in run_dir and slots_checkpoint."""
    if cfg.env not in SHIPPED_SLOTS or cfg.env == "Shapes2D":
        raise ValueError(f"--env {cfg.env!r}: ROCA here is for the continuous-action tasks; choose ObjectReaching "
                         "or BlockLifting")
    check_ranges(cfg, RANGES)
    check_device(cfg.device)
    if cfg.resume and cfg.overwrite:
        raise ValueError("--resume continues the run in --run-dir and --overwrite deletes it: pass one of them")
    cfg.run_dir = cfg.run_dir or os.path.join("runs", f"{cfg.env}_roca_s{cfg.seed}")
    cfg.slots_checkpoint = cfg.slots_checkpoint or SHIPPED_SLOTS[cfg.env]
    return cfg


# ----------------------------------------------------------------------------------------------
# The nets: world model (T, R with c), twin values and their targets, actor.
# ----------------------------------------------------------------------------------------------
class ROCA(nn.Module):
    def __init__(self, slot_dim: int, frames: int, action_dim: int, hidden: int, gamma: float):
        super().__init__()
        self.frame_dim, self.action_dim, self.gamma = slot_dim // frames, action_dim, gamma
        self.transition = GNN(slot_dim, hidden, self.frame_dim, action_dim)        # T: the newest frame's slots
        self.reward = GNNHead(slot_dim, hidden, 2, zero_init=False, action_dim=action_dim)  # R and c's logit
        self.values = nn.ModuleList(GNNHead(slot_dim, hidden, 1, zero_init=False) for _ in range(2))
        self.target_values = copy.deepcopy(self.values).requires_grad_(False)
        self.actor = GNNHead(slot_dim, hidden, 2 * action_dim, zero_init=False)

    def next_slots(self, s, a):  # T(s, a): older frames shifted along, the newest predicted
        newest = self.transition(s, a)
        return newest if newest.shape[-1] == s.shape[-1] else torch.cat([s[..., self.frame_dim:], newest], dim=-1)

    def model(self, s, a):  # -> predicted next slots, reward [B], continuation logit [B]
        r, c = self.reward(s, a).unbind(-1)
        return self.next_slots(s, a), r, c

    def q(self, s, a, values):  # [B, 2]: Q of each twin value
        nxt, r, c = self.model(s, a)
        v = torch.cat([head(nxt) for head in values], dim=-1)
        return r[:, None] + self.gamma * torch.sigmoid(c)[:, None] * v

    def policy(self, s, sample: bool = True):  # -> action in (-1, 1) [B, A], log pi [B]
        mu, sigma = gaussian_params(self.actor(s))
        u = mu + sigma * torch.randn_like(mu) if sample else mu
        return torch.tanh(u), _log_prob_pre_tanh(u, mu, sigma)


def step(opt, loss, params, max_norm):
    """Minimise loss over params only (torch.autograd.grad: other nets the loss reaches keep their gradients)."""
    for p, g in zip(params, torch.autograd.grad(loss, params)):
        p.grad = g
    torch.nn.utils.clip_grad_norm_(params, max_norm)
    opt.step()


def update(net: ROCA, opts: dict, batch: dict, cfg: Config) -> dict:
    """One SAC update on a batch of transitions, in SAC's order: world model and values, then the actor on the
    updated critic; returns the losses."""
    s, a, r, d, s2 = batch["s"], batch["a"], batch["r"], batch["d"], batch["s2"]
    alpha = cfg.ent_coef
    pred, r_hat, c_logit = net.model(s, a)
    frame = net.frame_dim
    l_trans = ((pred[..., -frame:] - s2[..., -frame:]) ** 2).mean()     # the newest frame: the older ones are s's
    l_reward = F.mse_loss(r_hat, r)
    l_model = l_trans + l_reward + F.binary_cross_entropy_with_logits(c_logit, 1 - d)
    step(opts["model"], l_model, opts["model"].param_groups[0]["params"], cfg.max_grad_norm)
    with torch.no_grad():
        a_new, logp = net.policy(s)
        y = net.q(s, a_new, net.target_values).min(-1).values - alpha * logp
    l_value = sum(F.mse_loss(head(s)[:, 0], y) for head in net.values)
    step(opts["value"], l_value, list(net.values.parameters()), cfg.max_grad_norm)
    a_pi, logp_pi = net.policy(s)
    l_actor = (alpha * logp_pi - net.q(s, a_pi, net.values).min(-1).values).mean()
    step(opts["actor"], l_actor, list(net.actor.parameters()), cfg.max_grad_norm)
    with torch.no_grad():
        for p, tp in zip(net.values.parameters(), net.target_values.parameters()):
            tp.lerp_(p, cfg.tau)
    losses = {"total": l_model + l_value + l_actor, "value": l_value, "reward": l_reward, "policy": l_actor,
              "consistency": l_trans}
    losses = {k: v.item() for k, v in losses.items()}
    if not all(np.isfinite(list(losses.values()))):
        raise FloatingPointError(f"non-finite ROCA loss {losses}; stopping without saving, so the last checkpoint "
                                 "is kept. Try a lower --lr, then --resume")
    return losses


def make_optimizers(net: ROCA, cfg: Config) -> dict:
    """The actor's loss also reaches T, R and V (Q is made from them): only the actor's optimizer steps on it."""
    model = list(net.transition.parameters()) + list(net.reward.parameters())
    return {"model": torch.optim.Adam(model, cfg.lr), "value": torch.optim.Adam(net.values.parameters(), cfg.lr),
            "actor": torch.optim.Adam(net.actor.parameters(), cfg.lr)}


# ----------------------------------------------------------------------------------------------
# The run: random warm-up, then act with pi and learn at the replay ratio; evaluate, checkpoint, resume.
# ----------------------------------------------------------------------------------------------
class Replay:
    """Transitions (s, a, r, d, newest frame of s'); s' is s's newer frames followed by that one."""

    def __init__(self, capacity: int, num_slots: int, slot_dim: int, frame_dim: int, action_dim: int):
        self.data = {"s": torch.zeros(capacity, num_slots, slot_dim), "a": torch.zeros(capacity, action_dim),
                     "r": torch.zeros(capacity), "d": torch.zeros(capacity),
                     "s2": torch.zeros(capacity, num_slots, frame_dim)}
        self.size, self.frame_dim = 0, frame_dim

    def add(self, s, a, r, d, s2):
        for k, v in zip(("s", "a", "r", "d", "s2"), (s, a, r, d, s2[..., -self.frame_dim:])):
            self.data[k][self.size] = torch.as_tensor(v)
        self.size += 1

    def sample(self, n: int, gen: torch.Generator, device) -> dict:
        idx = torch.randint(self.size, (n,), generator=gen)
        b = {k: v[idx].to(device) for k, v in self.data.items()}
        if b["s2"].shape[-1] != b["s"].shape[-1]:
            b["s2"] = torch.cat([b["s"][..., self.frame_dim:], b["s2"]], dim=-1)
        return b

    def state_dict(self):
        return {"size": self.size, **{k: v[:self.size].clone() for k, v in self.data.items()}}

    def load_state_dict(self, state):
        self.size = state["size"]
        for k in self.data:
            self.data[k][:self.size] = state[k]


def open_run(cfg: Config) -> tuple[dict | None, str]:
    """Everything that can refuse the run, before any work and with the disk as it was; then the run dir made ready.
    Returns (the checkpoint to resume from or None, the slots file's sha256)."""
    check_run_dir(cfg)
    sha = check_slots(cfg)  # train.py's refusals of a missing, foreign or other-size slots file
    try:
        ck = None
        if cfg.resume:
            ck = load_checkpoint(os.path.join(cfg.run_dir, "checkpoint.pt"), (FORMAT,))
            check_resume_config(cfg, ck["config"], RESUME_MAY_CHANGE)
            if ck["slots_sha256"] != sha:
                raise ValueError(f"--resume: {cfg.slots_checkpoint!r} is not the slots file this run started with; "
                                 "put the original back, or start a new run (another --run-dir)")
            if cfg.env_steps <= ck["counters"]["env_steps"]:
                raise ValueError(f"--resume: the run already has {ck['counters']['env_steps']} env steps; pass a "
                                 "larger --env-steps")
    except (OSError, ValueError) as e:
        raise StartError(str(e)) from e
    prepare_run_dir(cfg)
    return ck, sha


def train(cfg: Config) -> dict:
    """A ROCA run in cfg.run_dir, or its continuation (cfg.resume). Returns its counters, the last success rate, the
    CSV path and `interrupted` (the signal that stopped it after saving; 0 = it finished)."""
    ck, sha = open_run(cfg)
    device = pick_device(cfg.device)
    configure_cpu(cfg.threads)
    random.seed(cfg.seed), np.random.seed(cfg.seed), torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    counters = dict(env_steps=0, updates=0, resumes=0, wall_time=0.0)
    timers = dict(encode=0.0, env=0.0, learn=0.0, eval=0.0)
    envs, eval_envs = make_envs(cfg, cfg.num_envs), make_envs(cfg, min(cfg.eval_episodes, 8))
    observer, eval_observer = Observer(cfg, device), Observer(cfg, device)
    action_dim = envs[0].action_space.shape[0]
    net = ROCA(observer.slot_dim, cfg.frame_stack, action_dim, cfg.hidden, cfg.gamma).to(device)
    opts = make_optimizers(net, cfg)
    replay = Replay(cfg.env_steps, observer.num_slots, observer.slot_dim, net.frame_dim, action_dim)
    rows: list[dict] = []
    if ck is not None:
        net.load_state_dict(ck["net"])
        for k, o in opts.items():
            o.load_state_dict(ck["optimizers"][k])
        replay.load_state_dict(ck["replay"])
        counters, rows = dict(ck["counters"], resumes=ck["counters"]["resumes"] + 1), ck["log"]
        timers.update(ck["timers"])
        gen.set_state(ck["generator"]), torch.set_rng_state(ck["torch_rng"])
    ckpt_path, csv_path = os.path.join(cfg.run_dir, "checkpoint.pt"), os.path.join(cfg.run_dir, "progress.csv")

    def save() -> list[int]:
        with signals_held() as caught:
            atomic_torch_save({"format": FORMAT, "config": dataclasses.asdict(cfg), "net": net.state_dict(),
                               "optimizers": {k: o.state_dict() for k, o in opts.items()},
                               "replay": replay.state_dict(), "counters": dict(counters), "timers": dict(timers),
                               "log": rows, "generator": gen.get_state(), "torch_rng": torch.get_rng_state(),
                               "slots_sha256": sha}, ckpt_path)
        return caught

    def act(x: torch.Tensor, sample: bool) -> np.ndarray:
        with torch.no_grad():
            return net.policy(x, sample)[0].cpu().numpy()

    def evaluate() -> tuple[float, float]:
        eval_observer.reset()
        return evaluation_episodes(eval_envs, cfg.eval_episodes, lambda obs, infos: act(
            eval_observer(obs, np.stack([eval_observer.aux(i) for i in infos])), sample=False),
            restarted=eval_observer.reset)

    acc = {k: 0.0 for k in ("total", "value", "reward", "policy", "consistency", "n")}
    recent: list[bool] = []
    start = time.perf_counter() - counters["wall_time"]

    def log_row():
        t = time.perf_counter()
        success, ret = evaluate()
        timers["eval"] += time.perf_counter() - t
        n = max(acc["n"], 1)
        rows.append({"env_steps": counters["env_steps"], "updates": counters["updates"],
                     "wall_time": round(time.perf_counter() - start, 1), "success_rate": round(success, 4),
                     "mean_return": round(ret, 4), "train_success": round(float(np.mean(recent[-50:])), 4) if recent
                     else "", **{f"loss_{k}": round(acc[k] / n, 5) for k in acc if k != "n"},
                     **{f"time_{k}": round(v, 1) for k, v in timers.items()}})
        for k in acc:
            acc[k] = 0.0
        write_csv(csv_path, rows)
        print(f"env_steps {counters['env_steps']} updates {counters['updates']} success {success:.3f} "
              f"return {ret:.3f} wall {rows[-1]['wall_time']}s", flush=True)

    seeds = cfg.seed * 1000 + 100 * counters["resumes"]  # a resumed run starts fresh episodes
    first = [e.reset(seed=seeds + i) for i, e in enumerate(envs)]
    obs, aux = np.stack([o for o, _ in first]), np.stack([observer.aux(info) for _, info in first])
    pending, final = [None] * len(envs), [False] * len(envs)  # a transition awaiting its next state; episode over
    next_eval = (counters["env_steps"] // cfg.eval_interval + 1) * cfg.eval_interval
    next_ckpt = (counters["env_steps"] // cfg.checkpoint_interval + 1) * cfg.checkpoint_interval
    interrupted = 0
    try:
        while counters["env_steps"] < cfg.env_steps:
            t = time.perf_counter()
            x = observer(obs, aux)
            warm = counters["env_steps"] < cfg.start_training
            actions = np.random.uniform(-1, 1, (len(envs), action_dim)) if warm else act(x, sample=True)
            timers["encode"] += time.perf_counter() - t
            t, reset_ids = time.perf_counter(), []
            for i, env in enumerate(envs):
                if pending[i] is not None:  # x[i] is the state the last step led to
                    replay.add(*pending[i], x[i].cpu())
                    pending[i] = None
                if final[i]:  # x[i] was the episode's last observation
                    obs[i], info = env.reset()
                    aux[i], final[i] = observer.aux(info), False
                    reset_ids.append(i)
                    continue
                obs[i], r, term, trunc, info = env.step(actions[i])
                aux[i] = observer.aux(info)
                pending[i] = (x[i].cpu(), actions[i], float(r), float(term))
                counters["env_steps"] += 1
                if term or trunc:
                    final[i] = True
                    recent.append(bool(info.get("is_success", False)))
            if reset_ids:
                observer.reset(reset_ids)
            timers["env"] += time.perf_counter() - t
            t = time.perf_counter()
            owed = int((counters["env_steps"] - cfg.start_training) * cfg.replay_ratio)
            while counters["updates"] < owed and replay.size >= cfg.batch_size:
                losses = update(net, opts, replay.sample(cfg.batch_size, gen, device), cfg)
                counters["updates"] += 1
                for k, v in losses.items():
                    acc[k] += v
                acc["n"] += 1
            timers["learn"] += time.perf_counter() - t
            counters["wall_time"] = time.perf_counter() - start
            if counters["env_steps"] >= next_eval:
                log_row()
                next_eval += cfg.eval_interval
            if counters["env_steps"] >= next_ckpt:
                stop_if_signalled(save())
                next_ckpt += cfg.checkpoint_interval
        if not rows or rows[-1]["env_steps"] != counters["env_steps"]:
            log_row()
        counters["wall_time"] = time.perf_counter() - start
        save()
    except KeyboardInterrupt as e:
        interrupted = signal_of(e)
        counters["wall_time"] = time.perf_counter() - start
        with signals_held():
            if rows:
                write_csv(csv_path, rows)
            save()
    finally:
        for env in envs + eval_envs:
            env.close()
    last = rows[-1]["success_rate"] if rows else float("nan")
    result = {"env_steps": counters["env_steps"], "updates": counters["updates"], "success_rate": last,
              "csv": csv_path, "checkpoint": ckpt_path, "interrupted": interrupted}
    if interrupted:
        print(f"\ninterrupted: saved {ckpt_path} at {counters['env_steps']} env steps "
              f"({signal.Signals(interrupted).name}); continue with the run's own flags and --resume", file=sys.stderr)
    else:
        print(f"done: {counters['env_steps']} env steps, {counters['updates']} updates, eval success rate "
              f"{last:.3f} -> {csv_path}")
    return result


def main(argv: list[str] | None = None) -> dict:
    """The command line: exit 0 finished, 1 refused at the start (one `error:` line), 130 / 143 stopped by a signal
    after saving a checkpoint that --resume continues."""
    import tyro

    cfg = tyro.cli(Config, args=sys.argv[1:] if argv is None else argv)
    return run_command(lambda: validate(cfg), train)


if __name__ == "__main__":
    main()
