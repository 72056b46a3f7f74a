"""A training run's settings (paper §6, appendix; EZ-V2's): the Config dataclass, its presets and their checks.

`python minizero/train.py --help` lists every field with its one-line meaning and the paper's value. The field
defaults are the CPU preset, Object Reaching's recipe for 2 cores; `--preset shapes2d` and `--preset paper` change
what their dicts in PRESETS say, and every other flag overrides the preset (tyro).

    cfg = parse_config(["--env-steps", "5000"])   # the CPU preset with one change, checked by validate()
"""
from __future__ import annotations

import os
from dataclasses import dataclass

from minizero.common import (ABOVE_0, AT_LEAST_0, AT_LEAST_1, SHARE, SHARED_RANGES, Range, check_device,
                             check_ranges)
from minizero.envs import ENVS


@dataclass
class Config:
    """ObjectZero / EZ-V2 training run. Defaults are the CPU preset; `--preset paper` restores the paper's."""

    env: str = "ObjectReaching"
    """ObjectReaching | BlockLifting | Shapes2D (envs.py)."""
    agent: str = "objectzero"
    """objectzero (frozen slots + GNNs) | ez-v2 (monolithic CNN trained end to end)."""
    preset: str = "cpu"
    """cpu (small, for 2 cores) | shapes2d (cpu + the recipe that learns Shapes2D on 2 cores, PRESETS) |
    paper (OZ-fork oc_cw.yaml sizes, for a GPU)."""
    seed: int = 0
    """Seeds torch, numpy, python and the envs."""
    device: str = "auto"
    """auto (CUDA when present) | cpu | cuda (or cuda:N)."""
    run_dir: str = ""
    """Where progress.csv and checkpoint.pt go; default runs/<env>_<agent>_s<seed>."""
    resume: bool = False
    """Continue from <run_dir>/checkpoint.pt (counters, optimizer, replay buffer, RNG state)."""
    overwrite: bool = False
    """Start afresh in a run_dir that already holds a run, deleting its checkpoint.pt and progress.csv first. Without
    it (or --resume) such a run_dir is refused, so a run is never replaced by accident."""
    slots_checkpoint: str = ""
    """Frozen slots extractor (objectzero only); default: the env's entry in SHIPPED_SLOTS."""
    slots: str = "learned"
    """learned (the frozen extractor above) | oracle (ground-truth object slots from the simulator's masks: an
    upper bound that checks the learner apart from the encoder; not an image-only agent) | oracle-tip (ObjectReaching:
    oracle and one slot more, the fingertip's image pixel as a one-pixel object) | state (each object's simulator
    state: ObjectReachingEnv.object_states, fingertip, joint angles and velocities, cube positions and colours;
    BlockLiftingEnv.object_states, grip site, gripper opening, cube pose; checks the learner apart from images)."""
    env_steps: int = 30_000
    """Total environment steps (summed over self-play envs)."""
    num_envs: int = 4
    """Self-play envs stepped as one search batch (OZ-fork: 4)."""
    num_simulations: int = 16
    """Search simulations per move (paper: 32)."""
    num_candidates: int = 8
    """Root actions considered: top-m (discrete) or sampled candidates (continuous) (paper: 16)."""
    hidden: int = 128
    """Hidden width of every GNN / MLP (OZ-fork: 512)."""
    batch_size: int = 256
    """Replay samples per update (EZ-V2 and the authors' fork: 256)."""
    num_unroll: int = 5
    """Dynamics unroll steps per sample (EZ-V2: 5)."""
    td_steps: int = 5
    """n of the n-step TD target, l in eq. 3 (EZ-V2: 5)."""
    discount: float = 0.99
    """Per env step (EZ-V2 DMC)."""
    optimizer: str = "adamw"
    """adamw | adam | sgd (EZ-V2/OZ-fork: SGD momentum 0.9, wd 1e-4, 1% warm-up). adam adds the weight decay to the
    gradient, so that where the data's gradient is weaker than wd * w each weight shrinks by ~lr per update; adamw
    decays the weights apart from the step."""
    lr: float = 1e-3
    """Learning rate (OZ-fork SGD: 0.2; Block Lifting 0.02)."""
    weight_decay: float = 1e-4
    """EZ-V2: 1e-4."""
    max_grad_norm: float = 0.5
    """ObjectZero: 0.5 (paper §6); EZ-V2 uses 5."""
    replay_ratio: float = 0.125
    """Updates per env step (EZ-V2: ~1)."""
    start_training: int = 5_000
    """Transitions of the random warm-up collected before the first update (EZ-V2: 2000)."""
    target_update_interval: int = 200
    """Updates between refreshes of the lagged target network (EZ-V2: 200)."""
    start_mix_step: int = 20_000
    """T1 of eq. 3: updates before search values replace TD targets (EZ-V2 DMC: 4e4)."""
    fresh_threshold: int = 5_000
    """T2 of eq. 3: the newest T2 transitions always use TD (EZ-V2 DMC: 2e4)."""
    reanalyze_fraction: float = 0.25
    """Share of a batch whose policy targets a fresh search re-makes, stale samples first; those also take its
    search value where eq. 3 says so (EZ-V2: all)."""
    priority_alpha: float = 0.6
    """Prioritised replay exponent."""
    priority_beta: float = 0.4
    """Importance-weight exponent (weights clipped to [0.1, 1])."""
    value_max: float = 5.0
    """Value support: 51 bins over h(-value_max)..h(value_max) (EZ-V2 DMC: 299)."""
    zero_init_heads: bool = False
    """Zero the last layer of the reward and value heads as EZ-V2 does (the continuous policy head's always is:
    zeronet.NetConfig.zero_init_policy). A zero head passes no gradient to its GNN until its own weights grow."""
    reward_from: str = ""
    """ObjectZero reward GNN input: next (the paper: predicted next slots) | transition (current slots + action,
    MuZero's g(s, a)); '' = transition for Shapes2D, whose bump and goal rewards the next state does not show,
    next otherwise."""
    frame_stack: int = 2
    """Observations per state, oldest first (selfplay.Observer): slots [K, n*D] | images with 3n channels (OZ-fork
    oc_cw.yaml: 1; its EZ-V2 CausalWorld baseline, cw.yaml: 3). The finger takes several env steps to settle on a
    joint target, so where it goes next depends on its velocity, which one frame does not show. ObjectZero's
    dynamics shifts the older frames along and predicts only the newest (zeronet.NetConfig.stacked_frames)."""
    wide_scale: float = 1.0
    """Continuous: sigma multiplier of the wide root candidates (EZ-V2 std_magnification: 3)."""
    w_reward: float = 1.0
    """lambda_1 of eq. 1."""
    w_policy: float = 1.0
    """lambda_2 of eq. 1."""
    w_value: float = 0.25
    """lambda_3 of eq. 1."""
    w_consistency: float = 50.0
    """lambda_4 of eq. 1 (the paper: 2)."""
    w_entropy: float = 5e-3
    """Entropy bonus of the continuous policy (EZ-V2)."""
    eval_interval: int = 2_500
    """Env steps between evaluations."""
    eval_episodes: int = 30
    """Episodes per evaluation (paper Fig. 2: 30)."""
    eval_noise: bool = False
    """Evaluate with self-play's Gumbel noise (a sample of the improved policy, as OCRL samples PPO's actions)
    instead of noise-free (the paper). A noise-free policy that picks a Shapes2D bump, which leaves the state as it
    was, picks it again until the time limit."""
    checkpoint_interval: int = 2_500
    """Env steps between checkpoints."""
    max_episode_steps: int = 0
    """Episode time limit; 0 = the env's own (ObjectReaching, BlockLifting: 125; Shapes2D: 100)."""
    eval_only: bool = False
    """With --resume: evaluate the checkpoint in run_dir once with these evaluation flags (e.g. --eval-noise),
    print success rate and mean return, and train nothing."""
    workers: int = 0
    """Self-play Ray actors beside the learner, one CPU each (workers.py; pip install -r requirements-ray.txt);
    0 = self-play and learning take turns in one process."""
    reanalysis_workers: int = 0
    """Reanalysis Ray actors, one CPU each (workers.py): while the learner learns one batch they re-search the
    next, as EfficientZeroV2's batch workers do; 0 = the learner re-searches its own batch."""
    ray_address: str = ""
    """With --workers or --reanalysis-workers: the Ray cluster to join (`auto`, or the head's HOST:PORT from
    `ray start --head`); '' = a local Ray started for the run."""
    threads: int = 1
    """torch CPU threads; 0 = torch's default. 1: small search batches gain nothing from more, and torch's
    thread pool stalls badly when another process shares the cores (benchmarks/RESULTS.md)."""


PRESETS = {
    "cpu": {},
    # Shapes2D (discrete pushes on random layouts, one frame shows everything): Adam, a 1k warm-up, all 16
    # actions at the root, and evaluation with self-play's noise (a noise-free policy can repeat a bump forever).
    "shapes2d": dict(env="Shapes2D", frame_stack=1, optimizer="adam", start_training=1_000, num_candidates=16,
                     batch_size=64, eval_noise=True, env_steps=32_000, eval_interval=4_000, checkpoint_interval=4_000),
    "paper": dict(num_simulations=32, num_candidates=16, hidden=512, batch_size=256, optimizer="sgd", lr=0.2,
                  replay_ratio=1.0, start_training=2_000, start_mix_step=40_000, fresh_threshold=20_000,
                  reanalyze_fraction=1.0, env_steps=100_000, eval_interval=5_000, checkpoint_interval=5_000,
                  value_max=299.0, zero_init_heads=True, wide_scale=3.0, w_consistency=2.0, frame_stack=1),
}
AGENTS = ("objectzero", "ez-v2")
# The shipped slot extractor per env that the agent learns best from (data/slots/README.md): on Object Reaching the
# K 7 SLATE, whose slots hold the fingertip's and the target's positions best. The paper uses DINOSAUR for Block
# Lifting; ours has not separated objects yet, so Block Lifting falls back to SLATE.
SHIPPED_SLOTS = {"ObjectReaching": "data/slots/ObjectReaching_slate_k7.pt",
                 "Shapes2D": "data/slots/Shapes2D_slate_cnn.pt", "BlockLifting": "data/slots/BlockLifting_slate.pt"}


def parse_config(argv: list[str]) -> Config:
    """`--preset` picks the defaults, then every other flag overrides them (tyro)."""
    import tyro

    preset = "cpu"
    for i, a in enumerate(argv):
        if a == "--preset" and i + 1 < len(argv):
            preset = argv[i + 1]
        elif a.startswith("--preset="):
            preset = a.split("=", 1)[1]
    if preset not in PRESETS:
        raise ValueError(f"--preset {preset!r} is not known; choose one of {list(PRESETS)}")
    cfg = tyro.cli(Config, args=argv, default=Config(preset=preset, **PRESETS[preset]))
    return validate(cfg)


# Every numeric setting's range, from what it means (the message's words for it).
RANGES = {
    **SHARED_RANGES,
    "num_envs": (AT_LEAST_1, "self-play envs"),
    "num_simulations": (AT_LEAST_1, "search simulations per move"),
    "num_candidates": (AT_LEAST_1, "root actions the search considers"),
    "hidden": (AT_LEAST_1, "width of every GNN / MLP layer"),
    "batch_size": (AT_LEAST_1, "replay samples per update"),
    "num_unroll": (AT_LEAST_1, "dynamics steps per sample, the world model's training signal"),
    "td_steps": (AT_LEAST_1, "n of the n-step TD target"),
    "discount": (Range(0, 1, lo_open=True), "the per-step discount"),
    "weight_decay": (AT_LEAST_0, "0 = none"),
    "replay_ratio": (ABOVE_0, "updates per env step"),
    "start_training": (AT_LEAST_0, "env steps before the first update"),
    "target_update_interval": (AT_LEAST_1, "updates between target-net refreshes"),
    "start_mix_step": (AT_LEAST_0, "T1 of eq. 3, in updates"),
    "fresh_threshold": (AT_LEAST_0, "T2 of eq. 3, in transitions"),
    "reanalyze_fraction": (SHARE, "the share of a batch re-searched"),
    "priority_alpha": (AT_LEAST_0, "the priority exponent; 0 = uniform sampling"),
    "priority_beta": (SHARE, "the importance-weight exponent; 0 = no correction, 1 = full"),
    "value_max": (ABOVE_0, "the value support spans -value_max..value_max"),
    "frame_stack": (AT_LEAST_1, "observations per state; 1 = one"),
    "wide_scale": (ABOVE_0, "the sigma multiplier of the wide candidates"),
    **{w: (AT_LEAST_0, "a loss weight; 0 = the term is off")
       for w in ("w_reward", "w_policy", "w_value", "w_consistency", "w_entropy")},
    "checkpoint_interval": (AT_LEAST_1, "env steps between checkpoints"),
    "workers": (AT_LEAST_0, "self-play actors; 0 = none, one process"),
    "reanalysis_workers": (AT_LEAST_0, "reanalysis actors; 0 = none, the learner re-searches"),
}


def check_budgets(cfg: Config):
    """The run's budgets must allow at least one update: start_training and batch_size below env_steps, and
    the replay ratio owing one update over the env steps after start_training."""
    if cfg.start_training >= cfg.env_steps:
        raise ValueError(f"--start-training {cfg.start_training} must be below --env-steps {cfg.env_steps}: no "
                         f"update comes before start_training env steps; lower it or raise --env-steps")
    if cfg.batch_size >= cfg.env_steps:
        raise ValueError(f"--batch-size {cfg.batch_size} must be below --env-steps {cfg.env_steps}: an update "
                         f"samples batch_size transitions from a replay of at most about env_steps; lower it")
    if int((cfg.env_steps - cfg.start_training) * cfg.replay_ratio) < 1:
        raise ValueError(f"--replay-ratio {cfg.replay_ratio} owes no update over the {cfg.env_steps - cfg.start_training}"
                         f" env steps after --start-training; raise it or --env-steps")


def validate(cfg: Config) -> Config:
    """Refuse a setting the run cannot use, naming the flag, the value and the fix; fill in the defaults that
    depend on other settings (run_dir, slots_checkpoint, reward_from). Reads nothing on disk and writes nothing:
    the run dir and the checkpoints are checked when the run starts (open_run)."""
    if cfg.env not in ENVS:
        raise ValueError(f"--env {cfg.env!r} is not known; choose one of {', '.join(ENVS)}")
    if cfg.agent not in AGENTS:
        raise ValueError(f"--agent {cfg.agent!r} is not known; choose one of {AGENTS}")
    if cfg.preset not in PRESETS:
        raise ValueError(f"--preset {cfg.preset!r} is not known; choose one of {list(PRESETS)}")
    if cfg.optimizer not in ("adam", "adamw", "sgd"):
        raise ValueError(f"--optimizer {cfg.optimizer!r} is not known; choose adam, adamw or sgd")
    check_ranges(cfg, RANGES)
    check_budgets(cfg)
    check_device(cfg.device)
    if cfg.resume and cfg.overwrite:
        raise ValueError("--resume continues the run in --run-dir and --overwrite deletes it: pass one of them")
    if cfg.num_candidates < 2 and cfg.num_simulations > 1:
        raise ValueError("--num-candidates must be >= 2 for a search with several simulations")
    if not cfg.reward_from:
        cfg.reward_from = "transition" if cfg.env == "Shapes2D" and cfg.agent == "objectzero" else "next"
    if cfg.reward_from not in ("next", "transition"):
        raise ValueError(f"--reward-from {cfg.reward_from!r} is not known; choose next or transition")
    if cfg.reward_from == "transition" and cfg.agent != "objectzero":
        raise ValueError("--reward-from transition needs --agent objectzero (the EZ-V2 net reads r from s')")
    if cfg.eval_only and not cfg.resume:
        raise ValueError("--eval-only evaluates an existing checkpoint: add --resume and its --run-dir")
    if cfg.ray_address and not (cfg.workers or cfg.reanalysis_workers):
        raise ValueError(f"--ray-address {cfg.ray_address!r} joins a cluster for Ray actors: add --workers N or "
                         f"--reanalysis-workers N")
    if cfg.workers or cfg.reanalysis_workers:
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ValueError("--workers and --reanalysis-workers need Ray: pip install -r requirements-ray.txt (or "
                             "drop them to run in one process)") from None
    if not cfg.run_dir:
        cfg.run_dir = os.path.join("runs", f"{cfg.env}_{cfg.agent}_s{cfg.seed}")
    if cfg.slots not in ("learned", "oracle", "oracle-tip", "state"):
        raise ValueError(f"--slots {cfg.slots!r} is not known; choose learned, oracle, oracle-tip or state")
    if cfg.slots != "learned" and cfg.agent != "objectzero":
        raise ValueError(f"--slots {cfg.slots} needs --agent objectzero (EZ-V2 reads pixels)")
    if cfg.slots == "oracle-tip" and cfg.env != "ObjectReaching":
        raise ValueError(f"--slots oracle-tip is implemented for ObjectReaching only, not {cfg.env}; use --slots oracle")
    if cfg.slots == "state" and cfg.env not in ("ObjectReaching", "BlockLifting"):
        raise ValueError(f"--slots state is implemented for ObjectReaching and BlockLifting, not {cfg.env}; "
                         "use --slots oracle")
    if cfg.agent == "objectzero" and not cfg.slots_checkpoint:
        cfg.slots_checkpoint = SHIPPED_SLOTS.get(cfg.env, os.path.join("data", "slots", f"{cfg.env}_slate.pt"))
    return cfg
