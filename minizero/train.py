"""Train ObjectZero (or the monolithic EZ-V2 baseline): self-play, replay, reanalysis, eq. 1 (paper §3.2, §6).

    L_t = sum_k  1.0 L_R(u, r_k) + 1.0 L_P(pi, p_k) + 0.25 L_V(z, v_k) + 2.0 L_G(s_{t+k}, s^_{t+k})   (eq. 1)

over a 5-step unroll of the learned dynamics (gradients through it scaled by 0.5 per step), with
z the mixed value target of eq. 3 (targets.py) and L_G the consistency loss: MSE between predicted
and encoded next slots for ObjectZero (the encoder is frozen, §4.2), SimSiam negative cosine for EZ-V2.

Run (from the repo root):
    python minizero/train.py                                   # ObjectReaching, shipped slots, CPU preset
    python minizero/train.py --preset shapes2d --slots oracle  # Shapes2D: beats random after ~23 min
    python minizero/train.py --agent ez-v2                     # monolithic baseline, same loop
    python minizero/train.py --preset paper --device auto      # the paper's sizes (a GPU)
    python minizero/train.py --run-dir runs/x --resume         # continue runs/x/checkpoint.pt (same flags)
    python minizero/train.py --run-dir runs/x --overwrite      # start runs/x afresh (else a run dir with a run is refused)
The run directory gets progress.csv (the data of the paper's Fig. 2) and checkpoint.pt. Acting (the search on
the learned model, batched self-play, evaluation) is in selfplay.py.
"""
from __future__ import annotations

import contextlib
import dataclasses
import os
import random
import signal
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F

from minizero import gnn, targets
from minizero.common import (StartError, atomic_torch_save, atomic_write_text, check_resume_config, check_run_dir,
                             configure_cpu, file_sha256, pick_device, prepare_run_dir, signal_of, signals_held,
                             run_command, stop_if_signalled)
from minizero.config import AGENTS, PRESETS, RANGES, SHIPPED_SLOTS, Config, parse_config, validate  # noqa: F401
from minizero.selfplay import (Observer, SelfPlay, check_slots_checkpoint, check_slots_image_size, evaluate,
                               make_envs, run_search)
from minizero.supports import Support, scalar_to_support, squashed_normal_entropy, squashed_normal_log_prob
from minizero.zeronet import NetConfig


# ----------------------------------------------------------------------------------------------
# The networks (gnn.py) for an env and an observer (selfplay.py).
# ----------------------------------------------------------------------------------------------
def net_config(cfg: Config, env, observer: Observer) -> NetConfig:
    space = env.action_space
    kw = dict(num_actions=int(space.n)) if hasattr(space, "n") else dict(action_dim=int(space.shape[0]))
    if cfg.agent == "objectzero":
        kw.update(num_slots=observer.num_slots, slot_dim=observer.slot_dim, hidden=cfg.hidden,
                  stacked_frames=cfg.frame_stack)
    else:
        kw.update(image_size=env.observation_space.shape[0], in_channels=3 * cfg.frame_stack)
    value_support = Support(-cfg.value_max, cfg.value_max, 51)
    return NetConfig(arch="objectzero" if cfg.agent == "objectzero" else "monolithic",
                         value_support=value_support, zero_init_heads=cfg.zero_init_heads, reward_from=cfg.reward_from,
                         **kw)


# ----------------------------------------------------------------------------------------------
# The learner: targets (eq. 2-3, targets.py) and the loss of eq. 1 over the unroll.
# ----------------------------------------------------------------------------------------------
def scale_grad(x: torch.Tensor, scale: float) -> torch.Tensor:
    """Identity forward; gradient multiplied by `scale` (MuZero/EZ-V2: 0.5 through each dynamics step)."""
    return x * scale + x.detach() * (1 - scale)


def reanalysis_plan(replay: targets.Replay, idx, cfg: Config, update: int):
    """Which samples of the batch idx are re-searched: (use_td [B], the re-searched positions [S]). Eq. 3's mask,
    and reanalyze_fraction of the batch, stale samples (those that take the search value) first."""
    use_td = targets.use_td_mask(update, idx, replay.size, cfg.start_mix_step, cfg.fresh_threshold)
    order = torch.cat([(~use_td).nonzero().flatten(), use_td.nonzero().flatten()])  # stale first
    return use_td, order[: int(cfg.reanalyze_fraction * len(idx))]


def reanalyse(target_net, obs: torch.Tensor, cfg: Config, update: int, part: int = 0) -> dict:
    """The reanalysis search of update `update` from the roots obs [N, ...] (part `part` of them, when workers.py
    splits them over several actors), with Gumbel noise of its own seed: the same roots get the same search in
    the learner or in an actor. Returns the search's value, policy target and, continuous, its candidates."""
    gen = torch.Generator(device=obs.device).manual_seed(cfg.seed * 10**12 + update * 10**3 + part)
    out = run_search(target_net, obs, cfg, evaluation=False, gen=gen)
    return {"search_value": out.search_value.cpu(), "action_weights": out.action_weights.cpu(),
            "candidates": None if out.candidates is None else out.candidates.cpu()}


class TargetValues:
    """The target net's v(s) at replay rows (eq. 3's TD bootstrap), each row computed once until clear(). The
    target net changes only every target_update_interval updates (learn_step clears this then), and the replay
    only appends, so the B x (U+1) bootstrap rows of the batches in between are read here, not re-encoded."""

    def __init__(self):
        self.values, self.known = torch.zeros(0), torch.zeros(0, dtype=torch.bool)

    def clear(self):
        self.known[:] = False

    def __call__(self, target_net, obs: torch.Tensor, rows: torch.Tensor, device) -> torch.Tensor:
        """obs: the replay's observations [N, ...]; rows [...] -> values [...]."""
        grow = len(obs) - len(self.known)  # the replay's storage grew since the last call
        if grow > 0:
            self.values = torch.cat([self.values, torch.zeros(grow)])
            self.known = torch.cat([self.known, torch.zeros(grow, dtype=torch.bool)])
        flat = rows.flatten()
        need = flat[~self.known[flat]].unique()
        if len(need):
            with torch.no_grad():
                self.values[need] = target_net.initial_value(obs[need].to(device)).float().cpu()
            self.known[need] = True
        return self.values[rows]


def make_targets(replay: targets.Replay, idx, target_net, cfg: Config, update: int, device, phases=None,
                 plan=None, searched=None, values: TargetValues | None = None):
    """Value, policy and reward targets for the unroll of every sampled row (eq. 3). `plan` and `searched` (a
    function returning reanalyse's dict) come from workers.RayBatches, which re-searches in an actor; without
    them the search runs here. `values` keeps the target net's values across updates (learn_step's caller owns
    it); without it they are computed afresh."""
    phases = phases or no_phase  # defined with the learner step below
    values = values or TargetValues()
    D, U = replay.data, cfg.num_unroll
    end = D["episode_end"][idx]
    rows, state_mask = targets.unroll_rows(idx, end, U)  # [B, U+1]
    raw = idx[:, None] + torch.arange(U + 1)
    policy_mask = (raw < end[:, None]).float()  # rows with an action, hence a policy target
    target_net.eval()

    terminated = D["terminated"][idx]
    with phases("value targets"):
        z = targets.td_targets_for_unroll(rows, end, terminated, D["reward"],
                                          lambda r: values(target_net, D["obs"], r, device), cfg.td_steps, cfg.discount)
    policy, cands = D["policy"][rows].clone(), D["candidates"][rows].clone()  # [B, U+1, M], [B, U+1, M, act]
    # Reanalysis: a fresh search with the target net re-makes the policy targets of reanalyze_fraction of the
    # batch (EZ's policy reanalysis, from the first update), stale samples first; eq. 3 gives the stale ones
    # (after T1, older than T2) its search value as value target too.
    use_td, re = plan or reanalysis_plan(replay, idx, cfg, update)
    if len(re):
        r = rows[re]  # [S, U+1]
        with phases("reanalysis"):
            out = searched() if searched else reanalyse(target_net, D["obs"][r.flatten()].to(device), cfg, update)
        sv = out["search_value"].reshape(r.shape)
        absorbing = (r == end[re, None]) & terminated[re, None]  # a terminal state's value is 0
        z[re] = torch.where(use_td[re, None], z[re], torch.where(absorbing, torch.zeros_like(sv), sv))
        policy[re] = out["action_weights"].reshape(*r.shape, -1)
        if out["candidates"] is not None:
            cands[re] = out["candidates"].reshape(*r.shape, *out["candidates"].shape[1:])
    return dict(rows=rows, state_mask=state_mask, policy_mask=policy_mask, value=z, policy=policy,
                candidates=cands, reanalysed=len(re))


def unroll_loss(net, replay: targets.Replay, idx, weights, tg: dict, cfg: Config, device):
    """Eq. 1 summed over k = 0..U; returns the weighted total, the per-term means and new priorities."""
    D, U, c = replay.data, cfg.num_unroll, net.config
    rows = tg["rows"]
    m_state, m_pol = tg["state_mask"].to(device), tg["policy_mask"].to(device)
    z, pi, cands = tg["value"].to(device), tg["policy"].to(device), tg["candidates"].to(device)
    net.train()
    out = net.initial_inference(D["obs"][idx].to(device))
    state = out.state
    terms = {k: torch.zeros(len(idx), device=device) for k in ("value", "reward", "policy", "consistency", "entropy")}
    for k in range(U + 1):
        if k > 0:
            out = net.recurrent_inference(scale_grad(state, 0.5), D["action"][rows[:, k - 1]].to(device))
            state = out.state
            r = D["reward"][rows[:, k - 1]].to(device)
            r_target = scalar_to_support(r, c.reward_support)
            terms["reward"] += -(r_target * F.log_softmax(out.reward_logits, -1)).sum(-1) * m_state[:, k]
            with torch.no_grad():  # encoder slots (frozen) or the online encoder, stop-gradient (SimSiam)
                next_state = net.represent(D["obs"][rows[:, k]].to(device))
            terms["consistency"] += net.consistency_loss(state, next_state) * m_state[:, k]
        v_target = scalar_to_support(z[:, k], c.value_support)
        terms["value"] += -(v_target * F.log_softmax(out.value_logits, -1)).sum(-1) * m_state[:, k]
        if c.continuous:
            mu, sigma = out.policy
            logp = squashed_normal_log_prob(mu[:, None], sigma[:, None], cands[:, k])  # [B, M]
            terms["policy"] += -(pi[:, k] * logp).sum(-1) * m_pol[:, k]
            terms["entropy"] += -squashed_normal_entropy(mu, sigma) * m_pol[:, k]
        else:
            terms["policy"] += -(pi[:, k] * F.log_softmax(out.policy, -1)).sum(-1) * m_pol[:, k]
        if k == 0:
            priority = (out.value.detach() - z[:, 0]).abs()
    w = {"value": cfg.w_value, "reward": cfg.w_reward, "policy": cfg.w_policy,
         "consistency": cfg.w_consistency, "entropy": cfg.w_entropy if c.continuous else 0.0}
    per_sample = sum(w[k] * t for k, t in terms.items()) / (U + 1)
    total = (weights.to(device) * per_sample).mean()
    means = {k: t.mean() for k, t in terms.items()}
    return total, means, priority


class Phases:
    """Optional stopwatch for the learner's phases (benchmarks/bench_train.py): `with phases("name"): ...` adds the
    block's seconds to phases.seconds["name"]. Training passes no_phase, which costs nothing."""

    def __init__(self):
        self.seconds: dict[str, float] = {}

    @contextlib.contextmanager
    def __call__(self, name: str):
        t = time.perf_counter()
        yield
        self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t


def no_phase(name: str):
    return contextlib.nullcontext()


def learn_step(net, target_net, opt, replay: targets.Replay, cfg: Config, update: int, gen, device, ckpt: str = "",
               phases=no_phase, batches=None, values: TargetValues | None = None):
    """One update: sample a batch by priority, make its targets, minimise eq. 1, refresh priorities, and copy the
    net to the target net every target_update_interval updates. Returns (total loss, per-term means, targets).
    `batches` (workers.RayBatches) hands over a batch sampled and re-searched while the previous update learned;
    `values` (TargetValues) keeps the target net's values until that copy."""
    with phases("sample"):
        if batches:
            idx, weights, plan, searched = batches.next(replay, target_net, update, gen)
        else:
            idx, weights = replay.sample(cfg.batch_size, cfg.priority_alpha, cfg.priority_beta, gen)
            plan = searched = None
    tg = make_targets(replay, idx, target_net, cfg, update, device, phases, plan, searched, values)
    with phases("unroll"):
        total, means, prio = unroll_loss(net, replay, idx, weights, tg, cfg, device)
        check_finite(total, means, update, ckpt)
    with phases("backward"):
        opt.zero_grad(set_to_none=True)
        total.backward()
    with phases("optimizer"):
        torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm)
        opt.step()
        replay.update_priorities(idx, prio.detach().cpu())
        if (update + 1) % cfg.target_update_interval == 0:
            target_net.load_state_dict(net.state_dict())
            if values is not None:
                values.clear()
    return total, means, tg


def check_finite(total, means, update: int, ckpt: str):
    for name, v in {"total": total, **means}.items():
        if not torch.isfinite(v):
            raise FloatingPointError(
                f"non-finite {name} loss at update {update}; stopping without saving, so the last good "
                f"checkpoint {ckpt!r} is kept. Try a lower --lr or --max-grad-norm, then --resume.")


def make_optimizer(net, cfg: Config):
    if cfg.optimizer == "sgd":
        return torch.optim.SGD(net.parameters(), lr=cfg.lr, momentum=0.9, weight_decay=cfg.weight_decay)
    if cfg.optimizer == "adam":
        return torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    if cfg.optimizer == "adamw":
        return torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    raise ValueError(f"--optimizer {cfg.optimizer!r} is not known; choose adam, adamw or sgd")


def make_replay(cfg: Config, c: NetConfig, obs_shape) -> targets.Replay:
    """The buffer for this agent: images (uint8, EZ-V2) or slots (float), actions, and the search's policy over
    M entries (all discrete actions, or the sampled continuous candidates, stored with it)."""
    act_shape, act_dtype = ((c.action_dim,), torch.float32) if c.continuous else ((), torch.long)
    M = cfg.num_candidates if c.continuous else c.num_actions
    return targets.Replay(tuple(obs_shape), torch.uint8 if cfg.agent == "ez-v2" else torch.float32, act_shape,
                          act_dtype, M, (M, c.action_dim) if c.continuous else (0,))


def planned_updates(cfg: Config) -> int:
    return max(1, int((cfg.env_steps - cfg.start_training) * cfg.replay_ratio))


# ----------------------------------------------------------------------------------------------
# Plumbing at the edge: checkpoints (atomic; loaded with weights_only=True), the CSV log, the loop.
# ----------------------------------------------------------------------------------------------
LOG_FIELDS = ["env_steps", "updates", "wall_time", "success_rate", "mean_return", "train_success", "loss_total",
              "loss_value", "loss_reward", "loss_policy", "loss_consistency", "reanalysed", "time_encode",
              "time_search", "time_env", "time_learn", "time_eval"]


def write_csv(path: str, rows: list[dict]):
    lines = [",".join(LOG_FIELDS)] + [",".join(str(r.get(f, "")) for f in LOG_FIELDS) for r in rows]
    atomic_write_text("\n".join(lines) + "\n", path)


TRAIN_FORMAT = "minizero.train/1"


def load_checkpoint(path: str, formats: tuple[str, ...] = (TRAIN_FORMAT,)) -> dict:
    """A checkpoint dict, loaded with weights_only=True; clear errors for a missing, corrupt or foreign file.
    formats: the accepted "format" tags (worldmodel.py also takes its net-only export)."""
    if not os.path.exists(path):
        raise FileNotFoundError(f"no checkpoint at {path!r}; start without --resume or pass the --run-dir "
                                f"of an earlier run")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ValueError(f"checkpoint {path!r} is corrupt or not a minizero checkpoint "
                         f"({type(e).__name__}: {e}); delete it to start over") from e
    if not isinstance(ck, dict) or ck.get("format") not in formats:
        raise ValueError(f"{path!r} is not a minizero checkpoint of format {' or '.join(formats)}")
    return ck


# Settings added since a checkpoint was written, with the value its run used where that is not today's default.
BEFORE_ADDED = {"frame_stack": 1}


def saved_config(saved: dict) -> Config:
    """The Config of a checkpoint's config dict; settings this version no longer has are dropped (they shaped
    training, not the saved net), settings added since take the value the run had (BEFORE_ADDED) or their default."""
    known = {f.name for f in dataclasses.fields(Config)}
    return Config(**{**BEFORE_ADDED, **{k: v for k, v in saved.items() if k in known}})


# What a resumed run may set anew; every other setting must be the checkpoint's.
RESUME_MAY_CHANGE = {"resume", "run_dir", "env_steps", "eval_only", "eval_noise", "eval_episodes", "eval_interval",
                     "checkpoint_interval", "threads", "device", "overwrite", "workers",
                     "reanalysis_workers", "ray_address"}


def check_slots(cfg: Config) -> str:
    """The sha256 of the frozen slots checkpoint the run reads ('' if it reads none), refusing one that is missing
    or was pretrained on another env or scene (slots.load_checkpoint)."""
    if cfg.agent != "objectzero" or cfg.slots != "learned":
        return ""
    from minizero import slots

    try:
        check_slots_checkpoint(cfg)
        check_slots_image_size(cfg, slots.load_checkpoint(cfg.slots_checkpoint, env=cfg.env)[0])
    except (OSError, ValueError) as e:
        raise StartError(str(e)) from e
    return file_sha256(cfg.slots_checkpoint)


def resume_checkpoint(cfg: Config, slots_sha256: str) -> dict:
    """The run's checkpoint, if it can be continued as asked: readable, the same settings, the same slots file."""
    try:
        ck = load_checkpoint(os.path.join(cfg.run_dir, "checkpoint.pt"))
        check_resume_config(cfg, ck["config"], RESUME_MAY_CHANGE)
    except (OSError, ValueError) as e:
        raise StartError(str(e)) from e
    started = ck.get("slots_sha256", "")  # '' in checkpoints older than the hash
    if started and slots_sha256 and started != slots_sha256:
        raise StartError(f"--resume: the slots checkpoint {cfg.slots_checkpoint!r} is not the file this run started "
                         f"with (sha256 {started[:12]}... then, {slots_sha256[:12]}... now), and the net learned on "
                         f"that file's slots. Put the original file back, or start a new run (another --run-dir)")
    return ck


def open_run(cfg: Config) -> tuple[dict | None, str]:
    """Everything that can refuse the run, checked before any work with the disk left as it was (check_run_dir,
    check_slots, resume_checkpoint; the run dir must be writable), then the run dir made ready (prepare_run_dir).
    --eval-only writes nothing and needs none of it. Returns (the checkpoint to resume from or None, the slots file's sha256 or '')."""
    check_run_dir(cfg)
    slots_sha256 = check_slots(cfg)
    ck = resume_checkpoint(cfg, slots_sha256) if cfg.resume else None
    if cfg.eval_only:
        return ck, slots_sha256
    prepare_run_dir(cfg)
    return ck, slots_sha256


def train(cfg: Config) -> dict:
    """Run (or continue, cfg.resume) a training run in cfg.run_dir. Returns its counters, the last success rate, the
    file paths and `interrupted`: the number of the signal that stopped it after saving (0 = it finished)."""
    ck, slots_sha256 = open_run(cfg)
    device = pick_device(cfg.device)
    configure_cpu(cfg.threads)
    ckpt_path, csv_path = os.path.join(cfg.run_dir, "checkpoint.pt"), os.path.join(cfg.run_dir, "progress.csv")
    random.seed(cfg.seed), np.random.seed(cfg.seed), torch.manual_seed(cfg.seed)
    gen = torch.Generator(device=device).manual_seed(cfg.seed)
    counters = dict(env_steps=0, updates=0, resumes=0, wall_time=0.0)
    if ck is not None:
        counters = dict(ck["counters"], resumes=ck["counters"]["resumes"] + 1)
    # Partial episodes are not in the buffer: a resumed run starts fresh episodes (new seeds).
    seed_offset = 100 * counters["resumes"]
    play = None if cfg.workers else SelfPlay(cfg, device, seed_offset)  # with workers: Ray actors, below
    eval_envs = make_envs(cfg, min(cfg.eval_episodes, 8))
    eval_observer = Observer(cfg, device)  # its own slot state, loaded once for every evaluation
    net = gnn.make_net(net_config(cfg, eval_envs[0], eval_observer)).to(device)
    obs, info = eval_envs[0].reset(seed=0)
    obs_shape = eval_observer(obs[None], np.asarray(eval_observer.aux(info))[None]).shape[1:]
    eval_observer.reset()
    c = net.config
    replay = make_replay(cfg, c, obs_shape)
    target_net = gnn.make_net(c).to(device)
    opt = make_optimizer(net, cfg)
    rows: list[dict] = []
    if ck is not None:
        net.load_state_dict(ck["net"]), target_net.load_state_dict(ck["target_net"])
        opt.load_state_dict(ck["optimizer"]), replay.load_state_dict(ck["replay"])
        gen.set_state(ck["generator"]), torch.set_rng_state(ck["torch_rng"])
        rows = ck["log"]
    else:
        target_net.load_state_dict(net.state_dict())
    target_net.requires_grad_(False)
    if cfg.eval_only:
        success, ret = evaluate(net, cfg, eval_observer, eval_envs, gen)
        print(f"{ckpt_path}: {counters['env_steps']} env steps, {counters['updates']} updates: evaluation "
              f"success rate {success:.3f}, mean return {ret:.3f} ({cfg.eval_episodes} episodes, "
              f"{'with' if cfg.eval_noise else 'without'} Gumbel noise)")
        return {"env_steps": counters["env_steps"], "updates": counters["updates"], "success_rate": success,
                "mean_return": ret, "interrupted": 0}
    if play is None:
        from minizero.workers import RayPlay
        play = RayPlay(cfg, net, seed_offset)
    batches = None  # with reanalysis workers: the next batch, re-searched in an actor while this one learns
    if cfg.reanalysis_workers:
        from minizero.workers import RayBatches
        batches = RayBatches(cfg, c)
    if cfg.workers or cfg.reanalysis_workers:
        print(f"Ray actors: {cfg.workers} self-play, {cfg.reanalysis_workers} reanalysis", file=sys.stderr)
    values = TargetValues()  # the target net's values at replay rows, until its next refresh
    total_updates = planned_updates(cfg)
    warmup = max(1, total_updates // 100) if cfg.optimizer == "sgd" else 0  # OZ-fork: 1% warm-up

    def save() -> list[int]:
        """Write the checkpoint with stop signals held; returns the signals that came meanwhile."""
        with signals_held() as caught:
            atomic_torch_save({"format": TRAIN_FORMAT, "config": dataclasses.asdict(cfg), "net_config": c.to_dict(),
                               "net": net.state_dict(), "target_net": target_net.state_dict(),
                               "optimizer": opt.state_dict(), "replay": replay.state_dict(),
                               "generator": gen.get_state(), "torch_rng": torch.get_rng_state(),
                               "counters": dict(counters), "timers": dict(timers), "log": rows,
                               "slots_sha256": slots_sha256}, ckpt_path)
        return caught

    from tqdm import tqdm

    timers = dict(encode=0.0, search=0.0, env=0.0, learn=0.0, eval=0.0)  # cumulative seconds, across resumes
    if ck is not None:
        timers.update(ck.get("timers", {}))
    acc = {k: 0.0 for k in ("total", "value", "reward", "policy", "consistency", "reanalysed", "n")}
    recent: list[tuple[float, bool]] = []
    start = time.perf_counter() - counters["wall_time"]
    next_eval = (counters["env_steps"] // cfg.eval_interval + 1) * cfg.eval_interval
    next_ckpt = (counters["env_steps"] // cfg.checkpoint_interval + 1) * cfg.checkpoint_interval
    bar = tqdm(total=cfg.env_steps, initial=counters["env_steps"], desc=f"{cfg.agent} {cfg.env}", unit="step",
               disable=None)
    last_success = float("nan")

    def log_row():
        nonlocal last_success
        t = time.perf_counter()
        success, ret = evaluate(net, cfg, eval_observer, eval_envs, gen)
        timers["eval"] += time.perf_counter() - t
        last_success = success
        n = max(acc["n"], 1)
        rows.append({"env_steps": counters["env_steps"], "updates": counters["updates"],
                     "wall_time": round(time.perf_counter() - start, 1), "success_rate": round(success, 4),
                     "mean_return": round(ret, 4),
                     "train_success": round(float(np.mean([s for _, s in recent[-50:]])), 4) if recent else "",
                     **{f"loss_{k}": round(acc[k] / n, 5) for k in ("total", "value", "reward", "policy", "consistency")},
                     "reanalysed": int(acc["reanalysed"]), **{f"time_{k}": round(v, 1) for k, v in timers.items()}})
        for k in acc:
            acc[k] = 0.0
        write_csv(csv_path, rows)
        if bar.disable:  # no terminal: one line per evaluation instead of a progress bar
            print(f"env_steps {counters['env_steps']} updates {counters['updates']} success {success:.3f} "
                  f"return {ret:.3f} wall {rows[-1]['wall_time']}s", flush=True)

    interrupted = 0
    try:
        while counters["env_steps"] < cfg.env_steps:
            steps, finished = play.step(net, replay, gen, timers)
            counters["env_steps"] += steps
            recent += finished
            bar.update(steps)
            # Learn at the replay ratio once enough transitions are in the buffer.
            owed = int((counters["env_steps"] - cfg.start_training) * cfg.replay_ratio)
            while counters["updates"] < owed and replay.size > cfg.batch_size:
                t = time.perf_counter()
                u = counters["updates"]
                if warmup:
                    for g in opt.param_groups:
                        g["lr"] = cfg.lr * min(1.0, (u + 1) / warmup)
                total, means, tg = learn_step(net, target_net, opt, replay, cfg, u, gen, device, ckpt_path,
                                             batches=batches, values=values)
                counters["updates"] += 1
                acc["total"] += total.item()
                for k in ("value", "reward", "policy", "consistency"):
                    acc[k] += means[k].item()
                acc["reanalysed"] += tg["reanalysed"]
                acc["n"] += 1
                timers["learn"] += time.perf_counter() - t
            counters["wall_time"] = time.perf_counter() - start
            if counters["env_steps"] >= next_eval:
                log_row()
                next_eval += cfg.eval_interval
                bar.set_postfix(success=f"{last_success:.2f}", updates=counters["updates"])
            if counters["env_steps"] >= next_ckpt:
                stop_if_signalled(save())  # a signal during the write stops the run once the write is done
                next_ckpt += cfg.checkpoint_interval
        if not rows or rows[-1]["env_steps"] != counters["env_steps"]:
            log_row()
        counters["wall_time"] = time.perf_counter() - start
        save()  # the run is finished; a signal now has nothing left to stop
    except KeyboardInterrupt as e:
        interrupted = signal_of(e)
        counters["wall_time"] = time.perf_counter() - start
        with signals_held():  # a second signal does not cut the emergency save short
            if rows:
                write_csv(csv_path, rows)  # the last row may have been added but not written
            save()
    finally:
        bar.close()
        if batches:
            batches.close()
        play.close()
    result = {"env_steps": counters["env_steps"], "updates": counters["updates"], "success_rate": last_success,
              "csv": csv_path, "checkpoint": ckpt_path, "interrupted": interrupted}
    if interrupted:
        print(f"\ninterrupted: saved {ckpt_path} at {counters['env_steps']} env steps "
              f"({signal.Signals(interrupted).name}); continue with the run's own flags and --run-dir {cfg.run_dir} "
              f"--resume (the episodes under way are dropped)", file=sys.stderr)
        return result
    if counters["updates"] == 0:
        print(f"warning: no update was made: the replay held {replay.size} rows by --env-steps {cfg.env_steps}, "
              f"never more than --batch-size {cfg.batch_size} (an episode enters it when it ends); raise --env-steps "
              f"or lower --batch-size or --max-episode-steps", file=sys.stderr)
    print(f"done: {result['env_steps']} env steps, {result['updates']} updates, "
          f"eval success rate {last_success:.3f} -> {csv_path}")
    return result


def main(argv: list[str] | None = None) -> dict:
    """The command line. Exit status: 0 for a finished run; 1 for one refused at the start (one `error:` line,
    nothing changed on disk; 2 for a flag value the parser cannot read); 128 + the signal's number (130 SIGINT,
    143 SIGTERM) for one stopped by a signal, after saving a checkpoint that --resume continues."""
    return run_command(lambda: parse_config(sys.argv[1:] if argv is None else argv), train)


if __name__ == "__main__":
    main()
