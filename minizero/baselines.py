"""OCRL baseline of the paper's Fig. 2 (§6): PPO over the same frozen slots, pooled by a Transformer encoder.

OCRL (Yoon et al. 2023, github.com/jsikyoon/OCRL) feeds the K slots of a frozen object-centric encoder to
PPO (Schulman et al. 2017) through a Transformer encoder with a learned CLS token, whose output is the
features of the policy and value heads:

    h = TransformerEncoder([cls; W s^1_t; ...; W s^K_t])[0]           (OCRL poolings/common/transformer.py)
    L^CLIP = E_t[min(rho_t A_t, clip(rho_t, 1 - eps, 1 + eps) A_t)],  rho_t = pi(a_t | s_t) / pi_old(a_t | s_t)

PPO itself is stable-baselines3's (as in OCRL); only the features extractor and the evaluation are ours.
The slots are the same frozen SLATE / DINOSAUR extractor ObjectZero uses (slots.py), pre-initialised from
the previous step within an episode (§4.1). Defaults are OCRL's (configs/sb3/ppo.yaml, pooling/transformer.yaml,
sb3_acnet/mlp.yaml): 4 envs x 512 steps per rollout (2048 / num_envs), batch 32, lr 3e-4, ent 0, clip 0.2,
d_model 128, 8 heads, 1 post-LN layer, shared MLP 64-64 ReLU, heads 64 tanh, no orthogonal init.

Evaluation is train.py's: success rate and mean return over 30 episodes with the same episode seeds
(10_000 + episode) every time, logged against env steps to <run_dir>/progress.csv in train.py's columns,
so plot.py draws both. Needs `pip install -r requirements-baselines.txt` (stable-baselines3).

Run (from the repo root):
    python minizero/baselines.py --env ObjectReaching --env-steps 500000 --seed 0 \
        --run-dir data/results/ObjectReaching/ocrl/seed0
    python minizero/baselines.py --env Shapes2D --env-steps 100000 --lr 1e-4 --ent-coef 0.01
    python minizero/baselines.py --grid          # print the grid-search command lines (with the other flags given)
    python minizero/baselines.py --grid-table runs/grid/Shapes2D   # rank the grid runs found there

Grid (the paper grid-searches OCRL's hyper-parameters, §6, without listing the values; this is our
paper-like grid around OCRL's defaults, 3 x 2 x 2 x 2 x 2 = 48 runs per task and seed, see GRID):
    lr in {1e-4, 3e-4, 1e-3}, n_steps per env in {128, 512}, batch size in {32, 128},
    ent coef in {0.0, 0.01}, clip range in {0.1, 0.2}.
"""
from __future__ import annotations

import glob
import itertools
import os
import re
import sys
import time
from dataclasses import dataclass, fields

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn

from minizero.common import configure_cpu, pick_device
from minizero.selfplay import ORACLE_OBJECTS, oracle_slots
# the same slots, env options and CSV format as ObjectZero's runs
from minizero.train import SHIPPED_SLOTS, make_envs, write_csv

try:
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from stable_baselines3.common.vec_env import DummyVecEnv
except ImportError as e:  # optional dependency: only this baseline needs it
    raise ImportError("the OCRL baseline needs stable-baselines3: pip install -r requirements-baselines.txt") from e


@dataclass
class Config:
    """OCRL's PPO on frozen slots. Defaults are OCRL's (configs/sb3/ppo.yaml, pooling/transformer.yaml)."""

    env: str = "ObjectReaching"
    """ObjectReaching | BlockLifting | Shapes2D (envs.py)."""
    seed: int = 0
    """Seeds torch, numpy, python, PPO and the envs."""
    device: str = "auto"
    """auto (CUDA when present) | cpu | cuda."""
    run_dir: str = ""
    """Where progress.csv and model.zip go; default runs/<env>_ocrl_s<seed>."""
    slots_checkpoint: str = ""
    """Frozen slots extractor; default: the env's entry in train.py's SHIPPED_SLOTS (the same slots as ObjectZero)."""
    slots: str = "learned"
    """learned (the frozen extractor above) | oracle (ground-truth object slots from the simulator's masks,
    selfplay.oracle_slots: the same diagnostic upper bound as train.py's --slots oracle)."""
    env_steps: int = 500_000
    """Total env steps (summed over envs; rounded up to whole rollouts). OCRL: 2M."""
    num_envs: int = 4
    """Parallel envs (OCRL: 4)."""
    lr: float = 3e-4
    """Adam learning rate (OCRL: 3e-4)."""
    n_steps: int = 512
    """Rollout steps per env per update (OCRL: 2048 per rollout / 4 envs)."""
    batch_size: int = 32
    """Minibatch size (OCRL: 32)."""
    n_epochs: int = 10
    """Passes over each rollout (OCRL, SB3 default: 10)."""
    gamma: float = 0.99
    """Discount (OCRL: 0.99)."""
    gae_lambda: float = 0.95
    """GAE lambda (OCRL, SB3 default: 0.95)."""
    clip_range: float = 0.2
    """PPO clip epsilon (OCRL: 0.2)."""
    ent_coef: float = 0.0
    """Entropy bonus (OCRL: 0.0)."""
    vf_coef: float = 0.5
    """Value loss weight (OCRL: 0.5)."""
    max_grad_norm: float = 0.5
    """Gradient clipping (SB3 default: 0.5)."""
    d_model: int = 128
    """Transformer width (OCRL: 128)."""
    nhead: int = 8
    """Attention heads (OCRL: 8)."""
    num_layers: int = 1
    """Encoder layers (OCRL: 1)."""
    dim_feedforward: int = 2048
    """Feed-forward width of each layer (OCRL: torch's default 2048)."""
    dropout: float = 0.1
    """Dropout in the encoder (OCRL: torch's default 0.1; SB3 turns it off while collecting rollouts)."""
    eval_interval: int = 10_000
    """Env steps between evaluations."""
    eval_episodes: int = 30
    """Episodes per evaluation (paper Fig. 2: 30)."""
    eval_deterministic: bool = True
    """Act with the policy's mode in evaluation (as train.py's noise-free search; OCRL sampled)."""
    max_episode_steps: int = 0
    """Episode time limit; 0 = the env's own (ObjectReaching, BlockLifting: 125; Shapes2D: 100)."""
    threads: int = 0
    """torch CPU threads; 0 = torch's default. 1 is faster when other jobs share the cores."""
    grid: bool = False
    """Print the command lines of the hyper-parameter grid (GRID) for this env and seed, then exit."""
    grid_table: str = ""
    """Print a markdown table of the grid runs found under this folder (e.g. runs/grid/Shapes2D), then exit."""


# Our paper-like grid around OCRL's defaults (the paper does not list its values).
GRID = {"lr": [1e-4, 3e-4, 1e-3], "n_steps": [128, 512], "batch_size": [32, 128], "ent_coef": [0.0, 0.01],
        "clip_range": [0.1, 0.2]}


def validate(cfg: Config) -> Config:
    if cfg.env not in SHIPPED_SLOTS:
        raise ValueError(f"unknown environment {cfg.env!r}; valid names: {', '.join(SHIPPED_SLOTS)}")
    for name in ("env_steps", "num_envs", "n_steps", "n_epochs", "eval_interval", "eval_episodes", "d_model"):
        if getattr(cfg, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(cfg, name)}")
    if cfg.batch_size < 2:
        raise ValueError(f"--batch-size must be >= 2 (PPO normalises advantages per minibatch), got {cfg.batch_size}")
    if cfg.d_model % cfg.nhead:
        raise ValueError(f"--d-model {cfg.d_model} must be divisible by --nhead {cfg.nhead}")
    if not cfg.run_dir:
        cfg.run_dir = os.path.join("runs", f"{cfg.env}_ocrl_s{cfg.seed}")
    if cfg.slots not in ("learned", "oracle"):
        raise ValueError(f"--slots {cfg.slots!r} is not known; choose learned or oracle")
    if cfg.slots == "oracle":
        return cfg
    if not cfg.slots_checkpoint:
        cfg.slots_checkpoint = SHIPPED_SLOTS[cfg.env]
    if not os.path.exists(cfg.slots_checkpoint):
        raise FileNotFoundError(f"slots checkpoint {cfg.slots_checkpoint!r} not found; pretrain one with "
                                f"`python minizero/slots.py pretrain --env {cfg.env}` or pass --slots-checkpoint PATH")
    return cfg


# ----------------------------------------------------------------------------------------------
# Observations: the env's pixels -> the frozen extractor's slots, carried through an episode.
# ----------------------------------------------------------------------------------------------
class SlotsObservation(gym.Wrapper):
    """An env whose observation is the frozen slots float32 [K, D] of its image (one extractor per env)."""

    def __init__(self, env: gym.Env, model: nn.Module, device: str):
        from minizero.slots import SlotsExtractor

        super().__init__(env)
        self.extractor = SlotsExtractor(model, device)  # shares the frozen model, keeps its own slots
        K, D = self.extractor.num_slots, self.extractor.slot_dim
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (K, D), np.float32)

    def encode(self, obs: np.ndarray, info: dict) -> np.ndarray:  # uint8 [H, W, 3] -> float32 [K, D]
        return self.extractor.step(obs[None])[0].cpu().numpy().astype(np.float32)

    def start_episode(self):
        self.extractor.reset()  # fresh slots at episode start, pre-initialised from step t-1 afterwards

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.start_episode()
        return self.encode(obs, info), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self.encode(obs, info), reward, terminated, truncated, info


class OracleSlotsObservation(SlotsObservation):
    """An env whose observation is its ground-truth object slots float32 [N, 11] (selfplay.oracle_slots)."""

    def __init__(self, env: gym.Env, num_objects: int):
        gym.Wrapper.__init__(self, env)
        self.num_objects = num_objects
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (num_objects, 11), np.float32)

    def encode(self, obs: np.ndarray, info: dict) -> np.ndarray:
        return oracle_slots(obs[None], info["segmentation"][None], self.num_objects)[0].numpy()

    def start_episode(self):
        pass  # ground truth carries nothing from step to step


def make_slot_envs(cfg: Config, n: int, model: nn.Module | None, device: str) -> list[SlotsObservation]:
    envs = make_envs(cfg, n)  # train.make_envs reads env, max_episode_steps
    if cfg.slots == "oracle":
        return [OracleSlotsObservation(e, ORACLE_OBJECTS[cfg.env]) for e in envs]
    return [SlotsObservation(e, model, device) for e in envs]


# ----------------------------------------------------------------------------------------------
# The OCRL pooling: a Transformer encoder over the K slots, read out at a CLS token.
# ----------------------------------------------------------------------------------------------
class SlotTransformer(BaseFeaturesExtractor):
    """[B, K, D] slots -> [B, 64] features: Linear, prepend CLS, Transformer encoder, CLS output, shared MLP."""

    def __init__(self, observation_space: gym.spaces.Box, d_model: int = 128, nhead: int = 8, num_layers: int = 1,
                 dim_feedforward: int = 2048, dropout: float = 0.1, mlp: int = 64):
        super().__init__(observation_space, features_dim=mlp)
        slot_dim = observation_space.shape[-1]
        self.embed = nn.Linear(slot_dim, d_model)
        self.cls = nn.Parameter(torch.zeros(1, 1, d_model))  # OCRL: zeros, no positional encoding (slots are a set)
        layer = nn.TransformerEncoderLayer(d_model, nhead, dim_feedforward, dropout, batch_first=True)  # post-LN
        self.encoder = nn.TransformerEncoder(layer, num_layers, enable_nested_tensor=False)
        # OCRL's sb3_acnet/mlp.yaml shares two ReLU layers between policy and value; SB3 >= 1.8 has no shared
        # net_arch, so they sit here (the same network: the extractor is shared by both heads).
        self.shared = nn.Sequential(nn.Linear(d_model, mlp), nn.ReLU(), nn.Linear(mlp, mlp), nn.ReLU())

    def forward(self, slots: torch.Tensor) -> torch.Tensor:
        x = self.embed(slots)  # [B, K, d]
        x = torch.cat([self.cls.expand(len(x), -1, -1), x], dim=1)  # [B, K+1, d]
        return self.shared(self.encoder(x)[:, 0])  # CLS -> [B, 64]


def make_ppo(cfg: Config, vec_env, device: torch.device) -> PPO:
    policy_kwargs = dict(
        features_extractor_class=SlotTransformer,
        features_extractor_kwargs=dict(d_model=cfg.d_model, nhead=cfg.nhead, num_layers=cfg.num_layers,
                                       dim_feedforward=cfg.dim_feedforward, dropout=cfg.dropout),
        net_arch=dict(pi=[64], vf=[64]), activation_fn=nn.Tanh, ortho_init=False)  # OCRL sb3_acnet/mlp.yaml
    return PPO("MlpPolicy", vec_env, learning_rate=cfg.lr, n_steps=cfg.n_steps, batch_size=cfg.batch_size,
               n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, clip_range=cfg.clip_range,
               ent_coef=cfg.ent_coef, vf_coef=cfg.vf_coef, max_grad_norm=cfg.max_grad_norm,
               policy_kwargs=policy_kwargs, seed=cfg.seed, device=str(device), verbose=0)


# ----------------------------------------------------------------------------------------------
# Evaluation (train.py's protocol) and the CSV log, run from an SB3 callback.
# ----------------------------------------------------------------------------------------------
def evaluate(model: PPO, envs: list[SlotsObservation], episodes: int, deterministic: bool = True):
    """Success rate and mean return over `episodes` episodes seeded 10_000 + episode number (as train.py)."""
    started = min(len(envs), episodes)
    obs = np.stack([envs[i].reset(seed=10_000 + i)[0] for i in range(started)])  # [E, K, D]
    active, returns, results = list(range(started)), np.zeros(started), []
    while active:
        actions, _ = model.predict(obs, deterministic=deterministic)
        for i in list(active):
            o, r, term, trunc, info = envs[i].step(actions[i])
            returns[i] += r
            obs[i] = o
            if term or trunc:
                results.append((bool(info.get("is_success", False)), returns[i]))
                returns[i] = 0.0
                if started < episodes:
                    obs[i] = envs[i].reset(seed=10_000 + started)[0]
                    started += 1
                else:
                    active.remove(i)
    return float(np.mean([s for s, _ in results])), float(np.mean([r for _, r in results]))


class EvalLog(BaseCallback):
    """Every cfg.eval_interval env steps: evaluate, append a row, rewrite progress.csv atomically."""

    def __init__(self, cfg: Config, eval_envs: list, csv_path: str):
        super().__init__()
        self.cfg, self.eval_envs, self.csv_path = cfg, eval_envs, csv_path
        self.rows: list[dict] = []
        self.next_eval, self.recent, self.eval_time = cfg.eval_interval, [], 0.0
        self.start = time.perf_counter()

    def _on_step(self) -> bool:
        for done, info in zip(self.locals["dones"], self.locals["infos"]):
            if done:
                self.recent.append(bool(info.get("is_success", False)))
        if self.num_timesteps >= self.next_eval:
            self.log_row()
            while self.next_eval <= self.num_timesteps:
                self.next_eval += self.cfg.eval_interval
        return True

    def _on_training_end(self) -> None:
        if not self.rows or self.rows[-1]["env_steps"] != self.num_timesteps:
            self.log_row()

    def log_row(self):
        t = time.perf_counter()
        success, ret = evaluate(self.model, self.eval_envs, self.cfg.eval_episodes, self.cfg.eval_deterministic)
        self.eval_time += time.perf_counter() - t
        logged = self.model.logger.name_to_value  # the last PPO update's losses (SB3 names)
        rollout = self.cfg.n_steps * self.cfg.num_envs
        loss = {f"loss_{k}": round(float(logged[v]), 5) for k, v in
                (("total", "train/loss"), ("value", "train/value_loss"), ("policy", "train/policy_gradient_loss"))
                if v in logged}
        self.rows.append({"env_steps": self.num_timesteps,
                          "updates": self.model._n_updates * -(-rollout // self.cfg.batch_size),  # minibatch steps
                          "wall_time": round(time.perf_counter() - self.start, 1), "success_rate": round(success, 4),
                          "mean_return": round(ret, 4),
                          "train_success": round(float(np.mean(self.recent[-50:])), 4) if self.recent else "",
                          **loss, "time_eval": round(self.eval_time, 1)})
        write_csv(self.csv_path, self.rows)
        print(f"env_steps {self.num_timesteps} success {success:.3f} return {ret:.3f} "
              f"wall {self.rows[-1]['wall_time']}s", flush=True)


def train(cfg: Config) -> dict:
    from minizero.slots import load_checkpoint

    device = pick_device(cfg.device)
    configure_cpu(cfg.threads)
    model_slots = None
    if cfg.slots == "learned":
        model_slots, _ = load_checkpoint(cfg.slots_checkpoint, device=str(device))  # frozen; shared by every env
    vec_env = DummyVecEnv([lambda e=e: Monitor(e) for e in make_slot_envs(cfg, cfg.num_envs, model_slots, str(device))])
    eval_envs = make_slot_envs(cfg, min(cfg.eval_episodes, 8), model_slots, str(device))
    ppo = make_ppo(cfg, vec_env, device)  # seeds python, numpy, torch and the envs
    csv_path = os.path.join(cfg.run_dir, "progress.csv")
    log = EvalLog(cfg, eval_envs, csv_path)
    ppo.learn(total_timesteps=cfg.env_steps, callback=log)
    tmp = os.path.join(cfg.run_dir, f"model.tmp{os.getpid()}.zip")  # atomic, as every checkpoint here
    ppo.save(tmp)
    os.replace(tmp, os.path.join(cfg.run_dir, "model.zip"))
    last = log.rows[-1]
    print(f"done: {ppo.num_timesteps} env steps, eval success rate {last['success_rate']:.3f} -> {csv_path}")
    return {"env_steps": ppo.num_timesteps, "success_rate": last["success_rate"], "csv": csv_path}


def grid_commands(cfg: Config) -> list[str]:
    """One command line per point of GRID, each with its own run dir (runs/grid/<env>/<values>/seed<k>).
    Every other flag that differs from its default (e.g. --slots oracle, --threads 1) is carried into each line."""
    default, fixed = Config(), []
    skip = ("env", "seed", "env_steps", "run_dir", "grid", "grid_table")
    for f in fields(Config):
        value = getattr(cfg, f.name)
        if f.name in GRID or f.name in skip or value == getattr(default, f.name):
            continue
        flag = f.name.replace("_", "-")
        fixed.append((f"--{flag}" if value else f"--no-{flag}") if isinstance(value, bool) else f"--{flag} {value}")
    lines = []
    for values in itertools.product(*GRID.values()):
        flags = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in zip(GRID, values))
        name = "_".join(f"{k}{v}" for k, v in zip(GRID, values))
        lines.append(" ".join([f"python minizero/baselines.py --env {cfg.env} --seed {cfg.seed}",
                               f"--env-steps {cfg.env_steps}", *fixed, flags,
                               f"--run-dir runs/grid/{cfg.env}/{name}/seed{cfg.seed}"]))
    return lines


def grid_table(root: str, tail: int = 3) -> str:
    """Markdown table of the grid runs under root/<point>/seed<k>/progress.csv (or root/<point>/seed<k>.csv), one
    row per point, best first by the return over its last `tail` evaluations (one 30-episode evaluation is noisy);
    the last evaluation's return and success beside it; each a mean over the seeds found, +- their std where
    there are several."""
    from minizero.plot import read_run  # train.py's progress.csv -> {column: array}, sorted by env_steps

    pattern = re.compile("_".join(f"{k}(?P<{k}>[^_]+)" for k in GRID) + "$")
    points = {}
    for path in glob.glob(os.path.join(root, "*", "seed*", "progress.csv")) + \
            glob.glob(os.path.join(root, "*", "seed*.csv")):
        point = os.path.relpath(path, root).split(os.sep)[0]
        if pattern.match(point):
            points.setdefault(point, []).append(read_run(path))
    if not points:
        raise ValueError(f"no grid runs under {root!r}: expected <point>/seed<k>/progress.csv with point names like "
                         f"the run dirs of --grid ({grid_commands(Config())[0].split('/')[-2]})")

    def per_seed(point, key, last):  # each seed's mean over its last `last` evaluations
        return [run[key][-last:].mean() for run in points[point]]

    def cell(point, key, last, fmt):  # mean over seeds, and +- std over seeds (as in plot.py) where there are several
        values = per_seed(point, key, last)
        return format(np.mean(values), fmt) + (f" +- {np.std(values):.2f}" if len(values) > 1 else "")

    lines = ["| " + " | ".join(GRID) + f" | seeds | env steps | return (last {tail} evals) | return (last eval) "
             "| success (last eval) |", "|" + "---|" * (len(GRID) + 5)]
    for point in sorted(points, key=lambda p: -np.mean(per_seed(p, "mean_return", tail))):
        values = pattern.match(point).groupdict().values()
        steps = min(int(run["env_steps"][-1]) for run in points[point])
        lines.append(f"| {' | '.join(values)} | {len(points[point])} | {steps} "
                     f"| {cell(point, 'mean_return', tail, '+.2f')} | {cell(point, 'mean_return', 1, '+.2f')} "
                     f"| {cell(point, 'success_rate', 1, '.2f')} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None):
    import tyro

    cfg = tyro.cli(Config, args=sys.argv[1:] if argv is None else argv)
    if cfg.grid:
        print("\n".join(grid_commands(cfg)))
        return
    if cfg.grid_table:
        try:
            print(grid_table(cfg.grid_table))
        except ValueError as e:
            raise SystemExit(f"error: {e}")
        return
    try:
        cfg = validate(cfg)
    except (ValueError, FileNotFoundError) as e:
        raise SystemExit(f"error: {e}")
    train(cfg)


if __name__ == "__main__":
    main()
