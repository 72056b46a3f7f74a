"""Acting (paper §3.2, §6): what the agent sees, the batched Gumbel search it acts with, self-play and evaluation.

Observer turns env images into what the net reads: frozen slots (slots.py, §4.1), ground-truth object slots
(`--slots oracle` from the masks, `--slots state` from the simulator's state;
diagnostics) or raw images (EZ-V2).
SelfPlay steps several envs as one search batch and hands finished episodes to the replay; evaluate plays 30
fixed-seed episodes without Gumbel noise (Fig. 2).
train.py runs them; they read its Config (config.py).
"""
from __future__ import annotations

import os
import time

import numpy as np
import torch

from minizero import mcts, targets
from minizero.config import Config
from minizero.envs import make_env


# ----------------------------------------------------------------------------------------------
# What the net reads: frozen slots, ground-truth slots or images.
# ----------------------------------------------------------------------------------------------
# Objects per env in info["segmentation"] (ids 1..N): Shapes2D's 5 shapes; ObjectReaching's finger + 4 cubes;
# BlockLifting's robot + cube.
ORACLE_OBJECTS = {"Shapes2D": 5, "ObjectReaching": 5, "BlockLifting": 2}


def oracle_slots(obs: np.ndarray, seg: np.ndarray, num_objects: int) -> torch.Tensor:
    """Ground-truth slots from the simulator: one per object id, [E, N, 11] = present, centroid (y, x),
    box (y0, y1, x0, x1) in [-1, 1], sqrt(area), mean RGB. What a perfect object encoder could give."""
    E, H, W = seg.shape
    seg = torch.tensor(seg)  # a copy: the env's arrays may be read-only
    m = seg[:, None] == torch.arange(1, num_objects + 1)[None, :, None, None]  # [E, N, H, W]
    mf, area = m.float(), m.sum((2, 3)).float()                                                # area [E, N]
    present, denom = (area > 0).float(), area.clamp(min=1)
    ys, xs = torch.linspace(-1, 1, H), torch.linspace(-1, 1, W)

    def extent(any_, grid):  # first and last covered row (or column); 0 for an absent object
        lo = torch.where(any_, grid, torch.inf).amin(-1)                                     # +inf when absent
        hi = torch.where(any_, grid, -torch.inf).amax(-1)
        return torch.where(present > 0, lo, 0.0), torch.where(present > 0, hi, 0.0)

    cy, cx = (mf.sum(3) * ys).sum(-1) / denom, (mf.sum(2) * xs).sum(-1) / denom
    (y0, y1), (x0, x1) = extent(m.any(3), ys), extent(m.any(2), xs)
    rgb = torch.einsum("enhw,ehwc->enc", mf, torch.tensor(obs).float() / 255) / denom[..., None]
    size = (area / (H * W)).sqrt()
    return torch.cat([torch.stack([present, cy, cx, y0, y1, x0, x1, size], -1), rgb], -1)


def with_fingertip(seg: np.ndarray, tip: np.ndarray, tip_id: int) -> np.ndarray:
    """Object masks [H, W] with the fingertip's pixel tip (column, row) as object tip_id, ids from tip_id on cleared:
    --slots oracle-tip's masks, one object more than the task's (tip_id - 1) objects."""
    seg = seg.copy()
    seg[seg >= tip_id] = 0
    col, row = np.clip(np.floor(tip), 0, np.array(seg.shape[::-1]) - 1).astype(int)
    seg[row, col] = tip_id
    return seg


def check_slots_checkpoint(cfg: Config):
    """Refuse a --slots-checkpoint that is not there, with the commands that make or pick one."""
    if not os.path.isfile(cfg.slots_checkpoint):
        raise FileNotFoundError(
            f"slots checkpoint {cfg.slots_checkpoint!r} not found; pretrain one with "
            f"`python minizero/pretrain_slots.py pretrain --env {cfg.env}` or pass --slots-checkpoint PATH")


def check_slots_image_size(cfg: Config, model) -> None:
    """Refuse a slot model pretrained on images of another size than cfg.env's observations."""
    env = make_envs(cfg, 1)[0]
    size = env.observation_space.shape[0]
    env.close()
    if model.cfg.image_size != size:
        raise ValueError(f"{cfg.slots_checkpoint!r} was pretrained on {model.cfg.image_size}x{model.cfg.image_size} "
                         f"images but {cfg.env}'s are {size}x{size}: pass a slots checkpoint of {size}x{size} frames")


class Observer:
    """Env observations -> what the net reads: frozen slots (ObjectZero, §4.1), ground-truth slots
    (--slots oracle from info["segmentation"], oracle-tip with info["fingertip_pixel"]; --slots state,
    info["object_state"]) or raw images (EZ-V2). Callers pass observer.aux(info) beside the images.
    With cfg.frame_stack = n > 1 each env's last n observations are concatenated, oldest first, along the last
    axis: slots [E, K, n*D], images [E, H, W, 3n]; a new episode starts by repeating its first observation."""

    def __init__(self, cfg: Config, device: torch.device):
        self.device, self.extractor, self.oracle = device, None, 0
        self.stack, self.frames, self.fresh = cfg.frame_stack, None, set()
        self.tip = cfg.agent == "objectzero" and cfg.slots == "oracle-tip"  # ObjectReaching only (config.validate)
        self.state_dims = 14 if cfg.agent == "objectzero" and cfg.slots == "state" else 0  # numbers per object
        self.info_key = "object_state" if self.state_dims else "segmentation"
        if self.state_dims:  # ObjectReaching and BlockLifting (config.validate): one row per masked object
            self.num_slots, self.slot_dim = ORACLE_OBJECTS[cfg.env], self.state_dims * self.stack
        elif cfg.agent == "objectzero" and cfg.slots in ("oracle", "oracle-tip"):
            self.oracle = ORACLE_OBJECTS[cfg.env] + (cfg.slots == "oracle-tip")
            self.num_slots, self.slot_dim = self.oracle, 11 * self.stack
        elif cfg.agent == "objectzero":
            from minizero.slots import SlotsExtractor

            check_slots_checkpoint(cfg)
            self.extractor = SlotsExtractor.from_checkpoint(cfg.slots_checkpoint, str(device), env=cfg.env)
            self.num_slots, self.slot_dim = self.extractor.num_slots, self.extractor.slot_dim * self.stack

    def reset(self, indices=None):
        """Episode start for envs `indices` (None: all of them)."""
        if self.extractor is not None:
            self.extractor.reset(indices)
        if indices is None:
            self.frames, self.fresh = None, set()
        else:
            self.fresh.update(indices)

    def aux(self, info: dict) -> np.ndarray:
        """What the observer reads from an env's info beside its image: info[self.info_key]; for --slots oracle-tip
        the masks with the fingertip's pixel (info["fingertip_pixel"], column and row) as one more object, the last,
        and the ids past the task's objects (the fixed fingers) cleared."""
        if not self.tip:
            return info[self.info_key]
        return with_fingertip(info["segmentation"], info["fingertip_pixel"], self.oracle)

    def __call__(self, obs: np.ndarray, aux: np.ndarray | None = None) -> torch.Tensor:
        """uint8 [E, H, W, 3] and self.aux(info) per env (masks [E, H, W]; object states [E, K, 14]) ->
        slots [E, K, D] | images."""
        if self.state_dims:
            x = torch.tensor(aux[..., :self.state_dims], dtype=torch.float32, device=self.device)
        elif self.oracle:
            x = oracle_slots(obs, aux, self.oracle).to(self.device)
        elif self.extractor is None:  # a copy: the caller's obs array is overwritten by the next step
            x = torch.tensor(obs, device=self.device)
        else:
            x = self.extractor.step(obs)
        return x if self.stack == 1 else self._stacked(x)

    def _stacked(self, x: torch.Tensor) -> torch.Tensor:
        """This step's x [E, ...] after each env's last stack - 1 ones, along the last axis."""
        if self.frames is None or self.frames[0].shape != x.shape:
            self.frames, self.fresh = [x.clone() for _ in range(self.stack - 1)], set()
        for i in self.fresh:  # a new episode: its history is its first observation
            for f in self.frames:
                f[i] = x[i]
        self.fresh = set()
        out = torch.cat(self.frames + [x], dim=-1)
        self.frames = self.frames[1:] + [x.clone()]
        return out


# ----------------------------------------------------------------------------------------------
# The search the agent acts with (mcts.py) on the learned model.
# ----------------------------------------------------------------------------------------------
def run_search(net, x: torch.Tensor, cfg: Config, evaluation: bool, gen: torch.Generator) -> mcts.SearchOutput:
    """Gumbel search (mcts.py) from the roots x [B, ...] with the learned model."""
    net.eval()  # BatchNorm of the monolithic net in inference mode
    with torch.no_grad():
        root = net.initial_inference(x)
        n_policy = max(1, cfg.num_candidates // 4)  # EZ-V2: 4 of 16 from the policy, 12 with 3x sigma
        return mcts.gumbel_search(root, mcts.recurrent_fn_from_net(net), cfg.num_simulations, cfg.num_candidates,
                                  discount=cfg.discount, evaluation=evaluation, generator=gen,
                                  num_policy_samples=n_policy, num_wide_samples=cfg.num_candidates - n_policy,
                                  wide_scale=cfg.wide_scale)


def env_action(out: mcts.SearchOutput, i: int):
    """What env i is sent: the chosen candidate (continuous) or action index (discrete)."""
    if out.continuous_action is not None:
        return out.continuous_action[i].cpu().numpy().astype(np.float32)
    return int(out.action[i])


def stored_action(out: mcts.SearchOutput, i: int) -> torch.Tensor:
    if out.continuous_action is not None:
        return out.continuous_action[i].cpu()
    return out.action[i].cpu()


# ----------------------------------------------------------------------------------------------
# Acting: batched self-play and evaluation. An env whose episode ended is encoded once more (its
# final observation, the episode's last row) and reset on the next step, so one extractor call
# per step serves all envs and slot order is carried within every episode (§4.1).
# ----------------------------------------------------------------------------------------------
def make_envs(cfg: Config, n: int) -> list:
    kw = {}
    if cfg.max_episode_steps:
        kw["horizon" if cfg.env == "BlockLifting" else "max_steps"] = cfg.max_episode_steps
    return [make_env(cfg.env, **kw) for _ in range(n)]


class SelfPlay:
    def __init__(self, cfg: Config, device, seed_offset: int):
        self.cfg = cfg
        self.envs = make_envs(cfg, cfg.num_envs)
        self.observer = Observer(cfg, device)
        first = [e.reset(seed=cfg.seed * 1000 + seed_offset + i) for i, e in enumerate(self.envs)]
        self.obs = np.stack([o for o, _ in first])
        self.aux = np.stack([self.observer.aux(info) for _, info in first])  # read by --slots oracle | oracle-tip | state
        self.episodes = [self._new_episode() for _ in self.envs]
        self.final = [None] * len(self.envs)  # (terminated, return, success) of an episode awaiting its last row
        self.returns = np.zeros(len(self.envs))

    def close(self):
        for env in self.envs:
            env.close()

    @staticmethod
    def _new_episode():
        return {k: [] for k in ("obs", "action", "reward", "policy", "candidates", "root_value")}

    def step(self, net, replay: targets.Replay, gen, timers) -> tuple[int, list]:
        """One batched move in every env; finished episodes go to the replay. Returns (env steps, results)."""
        t0 = time.perf_counter()
        x = self.observer(self.obs, self.aux)
        t1 = time.perf_counter()
        out = run_search(net, x, self.cfg, evaluation=False, gen=gen)
        t2 = time.perf_counter()
        steps, finished = 0, []
        reset_ids = []
        for i, env in enumerate(self.envs):
            ep = self.episodes[i]
            ep["obs"].append(x[i].cpu())
            if self.final[i] is not None:  # x[i] is the final observation: close the episode, reset
                terminated, ret, success = self.final[i]
                replay.add_episode(ep, terminated)
                finished.append((ret, success))
                self.episodes[i], self.final[i], self.returns[i] = self._new_episode(), None, 0.0
                self.obs[i], info = env.reset()
                self.aux[i] = self.observer.aux(info)
                reset_ids.append(i)
                continue
            obs, r, term, trunc, info = env.step(env_action(out, i))
            steps += 1
            self.returns[i] += r
            ep["action"].append(stored_action(out, i))
            ep["reward"].append(float(r))
            ep["policy"].append(out.action_weights[i].cpu())
            ep["candidates"].append(out.candidates[i].cpu() if out.candidates is not None else torch.zeros(0))
            ep["root_value"].append(float(out.search_value[i]))
            self.obs[i], self.aux[i] = obs, self.observer.aux(info)
            if term or trunc:
                self.final[i] = (bool(term), float(self.returns[i]), bool(info.get("is_success", False)))
        if reset_ids:
            self.observer.reset(reset_ids)
        timers["encode"] += t1 - t0
        timers["search"] += t2 - t1
        timers["env"] += time.perf_counter() - t2
        return steps, finished


def evaluation_episodes(envs, episodes: int, act, restarted=None) -> tuple[float, float]:
    """Success rate and mean return over `episodes` episodes seeded 10_000 + episode number, the envs stepped as one
    batch: act(obs [E, ...], infos) gives one action per env; restarted(ids) hears which envs began a new episode.
    The one evaluation loop of train.py (ObjectZero, EZ-V2) and baselines.py (PPO)."""
    started = min(len(envs), episodes)
    first = [envs[i].reset(seed=10_000 + i) for i in range(started)]
    obs, infos = np.stack([o for o, _ in first]), [info for _, info in first]
    active, returns, results = list(range(started)), np.zeros(started), []
    while active:
        actions = act(obs, infos)
        reset_ids = []
        for i in list(active):
            obs[i], r, term, trunc, infos[i] = envs[i].step(actions[i])
            returns[i] += r
            if term or trunc:
                results.append((bool(infos[i].get("is_success", False)), returns[i]))
                returns[i] = 0.0
                if started < episodes:
                    obs[i], infos[i] = envs[i].reset(seed=10_000 + started)
                    started += 1
                    reset_ids.append(i)
                else:
                    active.remove(i)
        if reset_ids and restarted is not None:
            restarted(reset_ids)
    return float(np.mean([s for s, _ in results])), float(np.mean([r for _, r in results]))


def evaluate(net, cfg: Config, observer: Observer, envs, gen) -> tuple[float, float]:
    """Success rate and mean return over cfg.eval_episodes episodes, no Gumbel noise (paper Fig. 2).

    The same episode seeds every evaluation (10_000 + episode number), so curves compare like with like.
    cfg.eval_noise acts as self-play does instead (Gumbel noise: a sample of the improved policy).
    """
    observer.reset()

    def act(obs, infos):
        x = observer(obs, np.stack([observer.aux(info) for info in infos]))
        out = run_search(net, x, cfg, evaluation=not cfg.eval_noise, gen=gen)
        return [env_action(out, i) for i in range(len(obs))]

    return evaluation_episodes(envs, cfg.eval_episodes, act, observer.reset)
