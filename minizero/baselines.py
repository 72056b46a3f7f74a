"""The model-free object-centric baselines of the paper's Fig. 2 (§6): OCRL, OC-SA and OC-CA, all PPO.

OCRL (Yoon et al. 2023, github.com/jsikyoon/OCRL) feeds the K slots of a frozen object-centric encoder to
PPO (Schulman et al. 2017) through a Transformer encoder with a learned CLS token, whose output is the
features of the policy and value heads:

    h = TransformerEncoder([cls; W s^1_t; ...; W s^K_t])[0]           (OCRL poolings/common/transformer.py)
    L^CLIP = E_t[min(rho_t A_t, clip(rho_t, 1 - eps, 1 + eps) A_t)],  rho_t = pi(a_t | s_t) / pi_old(a_t | s_t)

PPO itself is stable-baselines3's (as in OCRL); only the features extractor (ppo_slots.py, with the slot
observations) and the evaluation are ours.
The slots are the same frozen SLATE / DINOSAUR extractor ObjectZero uses (slots.py), with the same rule for
where each step's Slot Attention starts (§4.1). Defaults are OCRL's (configs/sb3/ppo.yaml, pooling/transformer.yaml,
sb3_acnet/mlp.yaml): 4 envs x 512 steps per rollout (2048 / num_envs), batch 32, lr 3e-4, ent 0, clip 0.2,
d_model 128, 8 heads, 1 post-LN layer, shared MLP 64-64 ReLU, heads 64 tanh, no orthogonal init.

Checkpoints: model.zip and state.json at the first rollout start after each evaluation, at the end, and on Ctrl-C
or `kill` (SIGTERM), which stop the run at its next env step (exit status 130 / 143; 0 = finished, 1 = refused).
Each holds PPO as it was after its last finished update: a rollout still being collected is dropped, and its env
steps are not counted. A run dir that already holds a run is refused unless --resume continues it or --overwrite
replaces it (train.py's rules); every setting is checked before any work.

OC-SA and OC-CA (Stanic et al. 2023, "Learning to generalize with object-centric agents in the open world survival
game Crafter", `--method oc-sa | oc-ca`) read the env's pixels instead: their Slot Attention over a CNN is trained
online with the policy (not pretrained, not frozen; here by the PPO loss alone, no reconstruction term), and the
slots are pooled by self-attention with a CLS token (OC-SA, the Transformer encoder above) or by cross-attention
from one learned query (OC-CA):

    s_t = SlotAttention(CNN(o_t) + positions)                       (Locatello et al. 2020; K learned starting slots)
    OC-SA: h = TransformerEncoder([cls; W s^1_t; ...; W s^K_t])[0]    OC-CA: h = MultiHeadAttention(q, W s_t, W s_t)

Our CNN is small for 2 CPU cores (two 5x5 stride-2 convs and a 3x3 one: 16 x 16 positions at 64 px), and the
starting slots are learned (BO-QSA), so a frame's features are the same in a rollout and in PPO's update.

Evaluation is train.py's: success rate and mean return over 30 episodes with the same episode seeds
(10_000 + episode) every time, logged against env steps to <run_dir>/progress.csv in train.py's columns,
so plot.py draws both. Needs `pip install -r requirements-baselines.txt` (stable-baselines3).

Run (from the repo root):
    python minizero/baselines.py --env ObjectReaching --env-steps 500000 --seed 0 \
        --run-dir data/results/ObjectReaching/ocrl/seed0
    python minizero/baselines.py --method oc-sa --env ObjectReaching --env-steps 30000    # or --method oc-ca
    python minizero/baselines.py --env Shapes2D --env-steps 100000 --lr 1e-4 --ent-coef 0.01
    python minizero/baselines.py ... --resume    # continue a stopped run (same flags; --env-steps may grow)
    python minizero/baselines.py ... --overwrite # start afresh in a run dir that holds a run
    python minizero/baselines.py --grid          # print the grid-search command lines (with the other flags given)
    python minizero/baselines.py --grid-table runs/grid/Shapes2D/ocrl   # rank the grid runs found there
    python minizero/baselines.py --method oc-sa --grid-table runs/grid/ObjectReaching/oc-sa

Grids (the paper grid-searches the baselines' hyper-parameters, §6, without listing the values; these are ours,
see GRIDS): OCRL, around its defaults, 3 x 2 x 2 x 2 x 2 = 48 runs per task and seed:
    lr in {1e-4, 3e-4, 1e-3}, n_steps per env in {128, 512}, batch size in {32, 128},
    ent coef in {0.0, 0.01}, clip range in {0.1, 0.2};
OC-SA and OC-CA, 3 x 2 = 6 runs: lr in {1e-4, 3e-4, 1e-3}, ent coef in {0.0, 0.01}.
"""
from __future__ import annotations

import dataclasses
import glob
import itertools
import json
import os
import re
import signal
import sys
import time
import zipfile
from dataclasses import dataclass, fields

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn

from minizero.common import (ABOVE_0, AT_LEAST_0, AT_LEAST_1, SHARE, SHARED_RANGES, Range, StartError,
                             atomic_write, atomic_write_text, check_device, check_ranges, check_resume_config, check_run_dir,
                             configure_cpu, pick_device, prepare_run_dir, run_command, signals_held)
from minizero.selfplay import (ORACLE_OBJECTS, check_slots_checkpoint, check_slots_image_size, evaluation_episodes,
                               make_envs)
# the same slots and CSV format as ObjectZero's runs
from minizero.config import SHIPPED_SLOTS
from minizero.ppo_slots import OracleSlotsObservation, SlotsObservation, SlotTransformer
from minizero.slots import DEFAULT_SLOTS
from minizero.train import write_csv

try:
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv
except ImportError as e:  # optional dependency: only this baseline needs it
    raise ImportError("the OCRL baseline needs stable-baselines3: pip install -r requirements-baselines.txt") from e


@dataclass
class Config:
    """PPO on frozen slots (OCRL) or on pixels with online slots (OC-SA, OC-CA). Defaults are OCRL's
    (configs/sb3/ppo.yaml, pooling/transformer.yaml)."""

    method: str = "ocrl"
    """ocrl (PPO on the frozen slots, Transformer pooling) | oc-sa | oc-ca (PPO on pixels, Slot Attention trained
    online, pooled by self-attention / by cross-attention from a learned query)."""
    env: str = "ObjectReaching"
    """ObjectReaching | BlockLifting | Shapes2D (envs.py)."""
    seed: int = 0
    """Seeds torch, numpy, python, PPO and the envs."""
    device: str = "auto"
    """auto (CUDA when present) | cpu | cuda."""
    run_dir: str = ""
    """Where progress.csv, model.zip and state.json go; default runs/<env>_<method>_s<seed>."""
    resume: bool = False
    """Continue from <run_dir>/model.zip and state.json (PPO's weights, optimizer and step count; the CSV rows).
    The envs start new episodes, so a resumed run is not bit-exact with an uninterrupted one."""
    overwrite: bool = False
    """Start afresh in a run_dir that already holds a run, deleting its model.zip, state.json and progress.csv first.
    Without it (or --resume) such a run_dir is refused, so a run is never replaced by accident."""
    slots_checkpoint: str = ""
    """Frozen slots extractor; default: the env's entry in config.py's SHIPPED_SLOTS (the same slots as ObjectZero)."""
    slots: str = "learned"
    """ocrl: learned (the frozen extractor above) | oracle (ground-truth object slots from the simulator's masks,
    selfplay.oracle_slots: the same diagnostic upper bound as train.py's --slots oracle)."""
    num_slots: int = 0
    """oc-sa / oc-ca: slots of the online Slot Attention; 0 = the env's slot count (slots.DEFAULT_SLOTS)."""
    slot_dim: int = 64
    """oc-sa / oc-ca: slot size (and the CNN's width)."""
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
    """Print the command lines of the method's hyper-parameter grid (GRIDS) for this env and seed, then exit."""
    grid_table: str = ""
    """Print a markdown table of the method's grid runs found under this folder (e.g. runs/grid/Shapes2D/ocrl),
    then exit."""


# Our paper-like grids (the paper grid-searches each baseline without listing its values): around OCRL's PPO
# defaults for OCRL; for OC-SA and OC-CA, whose Slot Attention trains online (a run costs ~3x an OCRL run), the
# learning rate and the entropy bonus, the rest at OCRL's defaults.
GRID = {"lr": [1e-4, 3e-4, 1e-3], "n_steps": [128, 512], "batch_size": [32, 128], "ent_coef": [0.0, 0.01],
        "clip_range": [0.1, 0.2]}
ONLINE_SLOTS_GRID = {"lr": [1e-4, 3e-4, 1e-3], "ent_coef": [0.0, 0.01]}
GRIDS = {"ocrl": GRID, "oc-sa": ONLINE_SLOTS_GRID, "oc-ca": ONLINE_SLOTS_GRID}


# Every numeric setting's range, from what it means (train.RANGES' form: the message's words for it).
RANGES = {
    **SHARED_RANGES,
    "num_envs": (AT_LEAST_1, "parallel envs"),
    "n_steps": (AT_LEAST_1, "rollout steps per env per update"),
    "batch_size": (Range(2), "PPO normalises advantages per minibatch"),
    "n_epochs": (AT_LEAST_1, "passes over each rollout"),
    "gamma": (Range(0, 1, lo_open=True), "the per-step discount"),
    "gae_lambda": (SHARE, "GAE's lambda; 0 = one-step TD, 1 = Monte Carlo"),
    "clip_range": (ABOVE_0, "PPO's clip epsilon; 0 would stop all policy learning"),
    "ent_coef": (AT_LEAST_0, "the entropy bonus; 0 = none"),
    "vf_coef": (AT_LEAST_0, "the value loss weight"),
    "d_model": (AT_LEAST_1, "the Transformer's width"),
    "nhead": (AT_LEAST_1, "attention heads"),
    "num_layers": (AT_LEAST_1, "encoder layers"),
    "dim_feedforward": (AT_LEAST_1, "the feed-forward width"),
    "dropout": (SHARE, "the share of activations dropped"),
    "num_slots": (AT_LEAST_0, "slots of the online Slot Attention; 0 = the env's"),
    "slot_dim": (AT_LEAST_1, "the online slots' size"),
}
METHODS = ("ocrl", "oc-sa", "oc-ca")


def check_method(cfg: Config) -> None:
    if cfg.method not in METHODS:
        raise ValueError(f"--method {cfg.method!r} is not known; choose one of {', '.join(METHODS)}")


def validate(cfg: Config) -> Config:
    """Refuse a setting the run cannot use, naming the flag, the value and the fix; fill in the defaults that
    depend on other settings (run_dir, slots_checkpoint). Reads nothing on disk and writes nothing: the run dir and
    the files are checked when the run starts (open_run)."""
    check_method(cfg)
    if cfg.env not in SHIPPED_SLOTS:
        raise ValueError(f"--env {cfg.env!r} is not known; choose one of {', '.join(SHIPPED_SLOTS)}")
    if cfg.method != "ocrl" and (cfg.slots != "learned" or cfg.slots_checkpoint):
        raise ValueError(f"--method {cfg.method} learns its own slots from pixels: drop --slots and "
                         "--slots-checkpoint (they choose the frozen slots of --method ocrl)")
    if cfg.slots not in ("learned", "oracle"):
        raise ValueError(f"--slots {cfg.slots!r} is not known; choose learned or oracle")
    check_ranges(cfg, RANGES)
    check_device(cfg.device)
    rollout = cfg.n_steps * cfg.num_envs
    if cfg.batch_size > rollout:
        raise ValueError(f"--batch-size {cfg.batch_size} must be at most a rollout's {rollout} env steps (--n-steps "
                         f"{cfg.n_steps} x --num-envs {cfg.num_envs}); lower it or raise --n-steps")
    if cfg.d_model % cfg.nhead:
        raise ValueError(f"--d-model {cfg.d_model} must be divisible by --nhead {cfg.nhead}")
    if cfg.resume and cfg.overwrite:
        raise ValueError("--resume continues the run in --run-dir and --overwrite deletes it: pass one of them")
    if not cfg.run_dir:
        cfg.run_dir = os.path.join("runs", f"{cfg.env}_{cfg.method}_s{cfg.seed}")
    if cfg.method == "ocrl" and cfg.slots == "learned" and not cfg.slots_checkpoint:
        cfg.slots_checkpoint = SHIPPED_SLOTS[cfg.env]
    return cfg


# ----------------------------------------------------------------------------------------------
# Observations and networks (ppo_slots.py): what PPO steps, and its features extractor's settings.
# ----------------------------------------------------------------------------------------------
def make_slot_envs(cfg: Config, n: int, model: nn.Module | None, device: str) -> list[gym.Env]:
    """The envs PPO steps: their pixels (oc-sa, oc-ca), frozen slots or ground-truth slots (ocrl)."""
    envs = make_envs(cfg, n)  # train.make_envs reads env, max_episode_steps
    if cfg.method != "ocrl":
        return envs
    if cfg.slots == "oracle":
        return [OracleSlotsObservation(e, ORACLE_OBJECTS[cfg.env]) for e in envs]
    return [SlotsObservation(e, model, device) for e in envs]


def policy_kwargs(cfg: Config) -> dict:
    online = None if cfg.method == "ocrl" else dict(num_slots=cfg.num_slots or DEFAULT_SLOTS.get(cfg.env, 6),
                                                    slot_dim=cfg.slot_dim)
    return dict(
        features_extractor_class=SlotTransformer,
        features_extractor_kwargs=dict(d_model=cfg.d_model, nhead=cfg.nhead, num_layers=cfg.num_layers,
                                       dim_feedforward=cfg.dim_feedforward, dropout=cfg.dropout,
                                       pool="query" if cfg.method == "oc-ca" else "cls", online=online),
        net_arch=dict(pi=[64], vf=[64]), activation_fn=nn.Tanh, ortho_init=False)  # OCRL sb3_acnet/mlp.yaml


def make_ppo(cfg: Config, vec_env, device: torch.device) -> PPO:
    return PPO("MlpPolicy", vec_env, learning_rate=cfg.lr, n_steps=cfg.n_steps, batch_size=cfg.batch_size,
               n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, clip_range=cfg.clip_range,
               ent_coef=cfg.ent_coef, vf_coef=cfg.vf_coef, max_grad_norm=cfg.max_grad_norm,
               policy_kwargs=policy_kwargs(cfg), seed=cfg.seed, device=str(device), verbose=0)


# ----------------------------------------------------------------------------------------------
# Evaluation (train.py's protocol) and the CSV log, run from an SB3 callback.
# ----------------------------------------------------------------------------------------------
def evaluate(model: PPO, envs: list[SlotsObservation], episodes: int, deterministic: bool = True):
    """Success rate and mean return over `episodes` episodes seeded 10_000 + episode number (as train.py)."""
    return evaluation_episodes(envs, episodes, lambda obs, infos: model.predict(obs, deterministic=deterministic)[0])


class EvalLog(BaseCallback):
    """Every cfg.eval_interval env steps: evaluate, append a row, rewrite progress.csv atomically. After each
    evaluation, at the next rollout's start, save the checkpoint. Once a stop signal is in `stops` (Ctrl-C, SIGTERM;
    the list of common.signals_held) the run ends at the next env step, and `cut` says it ended early."""

    def __init__(self, cfg: Config, eval_envs: list, state: dict | None = None):
        super().__init__()
        self.cfg, self.eval_envs, state = cfg, eval_envs, state or {}
        self.csv_path, self.model_path, self.state_path = checkpoint_paths(cfg)
        self.rows: list[dict] = state.get("rows", [])
        self.next_eval, self.recent = state.get("next_eval", cfg.eval_interval), state.get("recent", [])
        self.eval_time = state.get("eval_time", 0.0)
        self.start = time.perf_counter() - state.get("wall_time", 0.0)
        self.stops: list[int] = []
        self.cut, self.unsaved, self.rollout_start = False, False, 0

    def _on_rollout_start(self) -> None:
        self.rollout_start = self.num_timesteps  # PPO has trained on every env step counted so far
        if self.unsaved:
            self.save(self.rollout_start)

    def _on_step(self) -> bool:
        for done, info in zip(self.locals["dones"], self.locals["infos"]):
            if done:
                self.recent = (self.recent + [bool(info.get("is_success", False))])[-50:]
        if self.num_timesteps >= self.next_eval:
            self.log_row()
            while self.next_eval <= self.num_timesteps:
                self.next_eval += self.cfg.eval_interval
        self.cut = bool(self.stops)
        return not self.cut

    def _on_training_end(self) -> None:
        if not self.cut and (not self.rows or self.rows[-1]["env_steps"] != self.num_timesteps):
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
                          "train_success": round(float(np.mean(self.recent)), 4) if self.recent else "",
                          **loss, "time_eval": round(self.eval_time, 1)})
        write_csv(self.csv_path, self.rows)
        self.unsaved = True
        print(f"env_steps {self.num_timesteps} success {success:.3f} return {ret:.3f} "
              f"wall {self.rows[-1]['wall_time']}s", flush=True)

    def save(self, env_steps: int) -> None:
        """model.zip and state.json, atomically, as PPO stands after its last update, which covered env_steps steps
        (a rollout being collected is dropped: PPO learns from it only once it is whole)."""
        counted, self.model.num_timesteps = self.model.num_timesteps, env_steps
        atomic_write(self.model_path, self.model.save)
        self.model.num_timesteps = counted
        state = dict(format=STATE_FORMAT, config=dataclasses.asdict(self.cfg), env_steps=env_steps, rows=self.rows,
                     next_eval=self.next_eval, recent=self.recent, eval_time=self.eval_time,
                     wall_time=time.perf_counter() - self.start)
        atomic_write_text(json.dumps(state), self.state_path)
        self.unsaved = False


# ----------------------------------------------------------------------------------------------
# Checkpoints: model.zip (SB3's save: weights, optimizer, step counts) beside state.json (the log's state).
# ----------------------------------------------------------------------------------------------
STATE_FORMAT = "minizero.baselines/1"
# What a resumed run may set anew; every other setting must be the run's own (as train.py's RESUME_MAY_CHANGE).
RESUME_MAY_CHANGE = {"resume", "run_dir", "env_steps", "eval_episodes", "eval_interval", "threads", "device",
                     "overwrite"}
RUN_FILES = ("model.zip", "state.json", "progress.csv")  # a run dir holding any of them holds a run


def checkpoint_paths(cfg: Config) -> tuple[str, str, str]:
    return tuple(os.path.join(cfg.run_dir, name) for name in ("progress.csv", "model.zip", "state.json"))


def load_state(cfg: Config) -> dict:
    """--resume: the run's state.json, checked against the command line; clear errors for missing or bad files."""
    _, model_path, state_path = checkpoint_paths(cfg)
    for path in (model_path, state_path):
        if not os.path.exists(path):
            raise FileNotFoundError(f"--resume: no {path!r}; start without --resume or pass the --run-dir of a "
                                    f"baselines.py run")
    try:
        with open(state_path) as f:
            state = json.load(f)
        assert isinstance(state, dict) and state.get("format") == STATE_FORMAT
    except (ValueError, AssertionError):
        raise ValueError(f"--resume: {state_path!r} is not a baselines.py state file (corrupt or foreign); "
                         f"start the run again without --resume") from None
    if not zipfile.is_zipfile(model_path):
        raise ValueError(f"--resume: {model_path!r} is not an SB3 model file (corrupt); start again without --resume")
    check_resume_config(cfg, state["config"], RESUME_MAY_CHANGE)
    if cfg.env_steps <= state["env_steps"]:
        raise ValueError(f"--resume: the run already has {state['env_steps']} env steps; pass a larger --env-steps")
    return state


def open_run(cfg: Config) -> tuple[dict | None, nn.Module | None]:
    """Everything that can refuse the run, checked before any work with the disk left as it was (common.check_run_dir,
    load_state with --resume, the slots checkpoint), then the run dir made ready (common.prepare_run_dir). Returns
    (the state to resume from or None, the frozen slots model on the CPU or None with --slots oracle)."""
    from minizero.slots import load_checkpoint

    check_run_dir(cfg, RUN_FILES)
    try:
        state = load_state(cfg) if cfg.resume else None
        model_slots = None
        if cfg.method == "ocrl" and cfg.slots == "learned":
            check_slots_checkpoint(cfg)
            model_slots = load_checkpoint(cfg.slots_checkpoint, env=cfg.env)[0]
            check_slots_image_size(cfg, model_slots)
    except (OSError, ValueError) as e:
        raise StartError(str(e)) from e
    prepare_run_dir(cfg, RUN_FILES)
    return state, model_slots


def train(cfg: Config) -> dict:
    """A PPO run in cfg.run_dir, or its continuation (cfg.resume). Returns its env steps, the last success rate, the
    CSV path and `interrupted`: the number of the signal that stopped it after saving (0 = it finished)."""
    state, model_slots = open_run(cfg)
    device = pick_device(cfg.device)
    configure_cpu(cfg.threads)
    if model_slots is not None:
        model_slots.to(device)  # frozen, shared by every env
    vec_env = DummyVecEnv([lambda e=e: Monitor(e) for e in make_slot_envs(cfg, cfg.num_envs, model_slots, str(device))])
    eval_envs = make_slot_envs(cfg, min(cfg.eval_episodes, 8), model_slots, str(device))
    log = EvalLog(cfg, eval_envs, state)
    if state is None:
        ppo = make_ppo(cfg, vec_env, device)  # seeds python, numpy, torch and the envs
    else:  # SB3's own load; the extractor class is passed again, as the zip's pickle may name __main__
        ppo = PPO.load(log.model_path, env=vec_env, device=str(device),
                       custom_objects={"policy_kwargs": policy_kwargs(cfg)})
        print(f"resumed {log.model_path} at {ppo.num_timesteps} env steps", flush=True)

    # A stop signal is held, never cutting an update or a write short: learn ends at the next env step, then saves.
    with signals_held() as stops:
        log.stops = stops
        ppo.learn(total_timesteps=cfg.env_steps - ppo.num_timesteps, callback=log, reset_num_timesteps=state is None)
        steps = log.rollout_start if log.cut else ppo.num_timesteps
        log.save(steps)
    interrupted = log.stops[0] if log.cut else 0  # a signal after the last env step has nothing left to stop
    last = log.rows[-1] if log.rows else {"success_rate": float("nan")}
    result = {"env_steps": steps, "success_rate": last["success_rate"], "csv": log.csv_path, "interrupted": interrupted}
    if interrupted:
        print(f"\ninterrupted: saved {log.model_path} at {steps} env steps ({signal.Signals(interrupted).name}); "
              f"continue with the run's own flags and --run-dir {cfg.run_dir} --resume", file=sys.stderr)
        return result
    print(f"done: {steps} env steps, eval success rate {last['success_rate']:.3f} -> {log.csv_path}")
    return result


def grid_commands(cfg: Config) -> list[str]:
    """One command line per point of the method's grid (GRIDS), each with its own run dir
    (runs/grid/<env>/<method>/<values>/seed<k>). Every other flag that differs from its default (e.g. --slots oracle,
    --threads 1) is carried into each line."""
    grid, default, fixed = GRIDS[cfg.method], Config(), []
    skip = ("env", "seed", "env_steps", "run_dir", "grid", "grid_table")
    for f in fields(Config):
        value = getattr(cfg, f.name)
        if f.name in grid or f.name in skip or value == getattr(default, f.name):
            continue
        flag = f.name.replace("_", "-")
        fixed.append((f"--{flag}" if value else f"--no-{flag}") if isinstance(value, bool) else f"--{flag} {value}")
    lines = []
    for values in itertools.product(*grid.values()):
        flags = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in zip(grid, values))
        name = "_".join(f"{k}{v}" for k, v in zip(grid, values))
        lines.append(" ".join([f"python minizero/baselines.py --env {cfg.env} --seed {cfg.seed}",
                               f"--env-steps {cfg.env_steps}", *fixed, flags,
                               f"--run-dir runs/grid/{cfg.env}/{cfg.method}/{name}/seed{cfg.seed}"]))
    return lines


def grid_table(root: str, method: str = "ocrl", tail: int = 3) -> str:
    """Markdown table of the grid runs of `method` under root/<point>/seed<k>/progress.csv (or
    root/<point>/seed<k>.csv), one row per point, best first by the return over its last `tail` evaluations (one
    30-episode evaluation is noisy); the last evaluation's return and success beside it; each a mean over the seeds
    found, +- their std where there are several."""
    from minizero.plot import read_run  # train.py's progress.csv -> {column: array}, sorted by env_steps

    grid = GRIDS[method]
    pattern = re.compile("_".join(f"{k}(?P<{k}>[^_]+)" for k in grid) + "$")
    points = {}
    for path in glob.glob(os.path.join(root, "*", "seed*", "progress.csv")) + \
            glob.glob(os.path.join(root, "*", "seed*.csv")):
        point = os.path.relpath(path, root).split(os.sep)[0]
        if pattern.match(point):
            points.setdefault(point, []).append(read_run(path))
    if not points:
        example = grid_commands(Config(method=method))[0].split("/")[-2]
        raise ValueError(f"no {method} grid runs under {root!r}: expected <point>/seed<k>/progress.csv with point "
                         f"names like the run dirs of --method {method} --grid ({example})")

    def per_seed(point, key, last):  # each seed's mean over its last `last` evaluations
        return [run[key][-last:].mean() for run in points[point]]

    def cell(point, key, last, fmt):  # mean over seeds, and +- std over seeds (as in plot.py) where there are several
        values = per_seed(point, key, last)
        return format(np.mean(values), fmt) + (f" +- {np.std(values):.2f}" if len(values) > 1 else "")

    lines = ["| " + " | ".join(grid) + f" | seeds | env steps | return (last {tail} evals) | return (last eval) "
             "| success (last eval) |", "|" + "---|" * (len(grid) + 5)]
    for point in sorted(points, key=lambda p: -np.mean(per_seed(p, "mean_return", tail))):
        values = pattern.match(point).groupdict().values()
        steps = min(int(run["env_steps"][-1]) for run in points[point])
        lines.append(f"| {' | '.join(values)} | {len(points[point])} | {steps} "
                     f"| {cell(point, 'mean_return', tail, '+.2f')} | {cell(point, 'mean_return', 1, '+.2f')} "
                     f"| {cell(point, 'success_rate', 1, '.2f')} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict | None:
    """The command line (train.main's exit statuses): 0 for a finished run; 1 for one refused at the start (one
    `error:` line, nothing changed on disk; 2 for a flag value the parser cannot read); 130 (SIGINT) or 143 (SIGTERM)
    for one stopped by a signal, after saving a checkpoint that --resume continues."""
    import tyro

    cfg = tyro.cli(Config, args=sys.argv[1:] if argv is None else argv)
    if cfg.grid or cfg.grid_table:
        try:
            check_method(cfg)
            print("\n".join(grid_commands(cfg)) if cfg.grid else grid_table(cfg.grid_table, cfg.method))
        except ValueError as e:
            raise SystemExit(f"error: {e}")
        return
    return run_command(lambda: validate(cfg), train)


if __name__ == "__main__":
    main()
