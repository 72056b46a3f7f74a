"""Self-play and reanalysis in Ray actors beside the learner, as EfficientZeroV2 lays out its workers:
`train.py --workers N --reanalysis-workers N`.

Self-play (`--workers N`, RayPlay): each actor owns `num_envs` envs, an observer (its own frozen slots extractor)
and a copy of the net, and plays a chunk of env steps per call with the weights it was sent. The learner keeps one
call in flight per actor: when one returns, its finished episodes go into the replay, the learner makes the updates
the replay ratio owes, and the actor gets its next call with the learner's current weights. Acting therefore runs
while the learner learns, at most one chunk ahead of it, and the replay ratio holds as in the single-process loop.
`RayPlay.step` has `selfplay.SelfPlay.step`'s signature, so train.py's loop is the same with or without workers.

Reanalysis (`--reanalysis-workers N`, RayBatches): a fresh search of a quarter of each batch with the target net,
most of an update's arithmetic. As EfficientZeroV2's batch workers prepare batches ahead of its learner, the next
batch is sampled and its roots re-searched by the actors while the learner learns the current one. That batch's
priorities are one update older than in one process, and its search uses the target net of the moment it was sent
(the two differ only on the update after a target refresh); the search itself is train.reanalyse's, with the same
noise for the same roots.

    pip install -r requirements-ray.txt
    python minizero/train.py --reanalysis-workers 1            # a laptop's second core re-searches
    python minizero/train.py --workers 1 --reanalysis-workers 1    # self-play in an actor too (three processes)
    RAY_worker_niceness=0 ray start --head --num-cpus 1      # or a cluster: on the head (a core left for the learner),
    RAY_worker_niceness=0 ray start --address HEAD_IP:6379     # on each other machine (same repo, same paths),
    python minizero/train.py --workers 4 --reanalysis-workers 4 --ray-address auto   # then the run, from the head
"""
from __future__ import annotations

import dataclasses
import os
import signal

import torch

from minizero import gnn
from minizero.common import configure_cpu
from minizero.selfplay import SelfPlay


class Episodes:
    """Stands in for the replay in an actor: keeps the finished episodes that SelfPlay.step hands it."""

    def __init__(self):
        self.items = []

    def add_episode(self, episode: dict, terminated: bool):
        self.items.append((episode, terminated))


class Player:
    """One actor: SelfPlay with its own envs, observer, net copy and search generator (one torch thread)."""

    def __init__(self, cfg, net_config: dict, seed_offset: int):
        self.cfg = cfg  # train.Config
        configure_cpu(self.cfg.threads)
        self.play = SelfPlay(self.cfg, torch.device("cpu"), seed_offset)
        self.net = gnn.make_net(net_config)
        self.gen = torch.Generator().manual_seed(self.cfg.seed * 1000 + seed_offset)

    def play_steps(self, weights: dict, steps: int):
        """Play at least `steps` env steps with `weights`; returns (env steps, (return, success) of each finished
        episode, the finished episodes with their terminated flags, seconds spent encoding, searching, stepping)."""
        self.net.load_state_dict(weights)
        episodes, timers = Episodes(), dict(encode=0.0, search=0.0, env=0.0)
        done, finished = 0, []
        while done < steps:
            n, results = self.play.step(self.net, episodes, self.gen, timers)
            done, finished = done + n, finished + results
        return done, finished, episodes.items, timers


def chunk_steps(cfg) -> int:
    """Env steps per actor call: what ten updates owe at the replay ratio, and at least one move of every env."""
    return max(cfg.num_envs, round(10 / cfg.replay_ratio))


def start_ray(cfg) -> bool:
    """Join cfg.ray_address, or start a local Ray with a CPU for the learner and each actor, unless this process is
    in one already; returns whether it started one (and so shuts it down)."""
    import ray

    if ray.is_initialized():
        return False
    # Ray starts its workers at niceness 15, so on a busy machine the learner (0) starves the actors; a cluster's own
    # `ray start` reads the same variable: RAY_worker_niceness=0 ray start ...
    os.environ.setdefault("RAY_worker_niceness", "0")
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    ray.init(address=cfg.ray_address or None, include_dashboard=False, log_to_driver=False,
             num_cpus=None if cfg.ray_address else cfg.workers + cfg.reanalysis_workers + 1)
    for s, handler in handlers.items():  # ray.init exits on SIGTERM; train.py saves first
        signal.signal(s, handler)
    return True


def sent_config(cfg):
    """The run's config as an actor gets it: no actors of its own, and absolute paths, since the actors may start in
    another working directory (or machine)."""
    return dataclasses.replace(cfg, workers=0, reanalysis_workers=0, resume=False, slots_checkpoint=os.path.abspath(
        cfg.slots_checkpoint) if cfg.slots_checkpoint else "")


def put_weights(ray, net):
    """A net's weights in Ray's object store, on the CPU, for the actors to load."""
    return ray.put({k: v.detach().cpu() for k, v in net.state_dict().items()})


class RayPlay:
    """SelfPlay.step over cfg.workers Ray actors: each call waits for the first actor to finish its chunk, adds its
    episodes to the replay and sends it the next chunk with the net's current weights."""

    def __init__(self, cfg, net, seed_offset: int):
        import ray

        self.started_ray = start_ray(cfg)
        self.ray, self.chunk = ray, chunk_steps(cfg)
        actor = ray.remote(num_cpus=1)(Player)
        self.actors = [actor.remote(sent_config(cfg), net.config.to_dict(), seed_offset + w * cfg.num_envs)
                       for w in range(cfg.workers)]
        weights = put_weights(self.ray, net)
        self.pending = {a.play_steps.remote(weights, self.chunk): a for a in self.actors}

    def step(self, net, replay, gen, timers) -> tuple[int, list]:
        """The next actor's chunk into the replay; returns (env steps, results) as SelfPlay.step does (gen unused:
        each actor draws from its own generator)."""
        ready, _ = self.ray.wait(list(self.pending), num_returns=1)
        actor = self.pending.pop(ready[0])
        steps, finished, episodes, spent = self.ray.get(ready[0])
        for episode, terminated in episodes:
            replay.add_episode(episode, terminated)
        for k, v in spent.items():
            timers[k] += v
        self.pending[actor.play_steps.remote(put_weights(self.ray, net), self.chunk)] = actor
        return steps, finished

    def close(self):
        for a in self.actors:
            self.ray.kill(a)
        if self.started_ray:
            self.ray.shutdown()


class Searcher:
    """One reanalysis actor: a copy of the target net, searching the roots it is sent (train.reanalyse)."""

    def __init__(self, cfg, net_config: dict):
        self.cfg = cfg
        configure_cpu(self.cfg.threads)
        self.net = gnn.make_net(net_config)
        self.net.requires_grad_(False)

    def search(self, weights: dict | None, obs: torch.Tensor, update: int, part: int) -> dict | None:
        from minizero.train import reanalyse

        if weights is not None:  # sent when the target net changed
            self.net.load_state_dict(weights)
        return reanalyse(self.net, obs, self.cfg, update, part) if len(obs) else None


class RayBatches:
    """The learner's batches, each sampled one update ahead and re-searched by cfg.reanalysis_workers Ray actors
    (the roots split between them) while the learner learns the one before."""

    def __init__(self, cfg, net_config):
        import ray

        self.started_ray = start_ray(cfg)
        self.ray, self.cfg = ray, cfg
        actor = ray.remote(num_cpus=1)(Searcher)
        self.actors = [actor.remote(sent_config(cfg), net_config.to_dict()) for _ in range(cfg.reanalysis_workers)]
        self.ahead = None  # (update, idx, weights, plan, the actors' results) of the batch sent ahead
        self.sent_version = None  # the target net's version the actors hold

    def send(self, replay, target_net, update: int, learning: int, gen):
        """Sample update `update`'s batch and send its reanalysis roots to the actors, while the learner is at update
        `learning` (its target net refreshed after updates interval - 1, 2 interval - 1, ...)."""
        from minizero.train import reanalysis_plan
        from minizero.targets import unroll_rows

        cfg = self.cfg
        idx, weights = replay.sample(cfg.batch_size, cfg.priority_alpha, cfg.priority_beta, gen)
        plan = reanalysis_plan(replay, idx, cfg, update)
        rows, _ = unroll_rows(idx, replay.data["episode_end"][idx], cfg.num_unroll)
        obs = replay.data["obs"][rows[plan[1]].flatten()]
        version = learning // cfg.target_update_interval  # the target net's refreshes so far
        sd = None
        if version != self.sent_version:
            sd = put_weights(self.ray, target_net)
            self.sent_version = version
        parts = torch.tensor_split(obs, len(self.actors))
        refs = [a.search.remote(sd, p, update, i) for i, (a, p) in enumerate(zip(self.actors, parts))]
        return update, idx, weights, plan, refs

    def next(self, replay, target_net, update: int, gen):
        """Update `update`'s batch (idx, priority weights, reanalysis plan, a function that waits for its search),
        after sending the next one's."""
        if self.ahead is None or self.ahead[0] != update:  # the first update, or a caller that skipped one
            self.ahead = self.send(replay, target_net, update, update, gen)
        _, idx, weights, plan, refs = self.ahead
        self.ahead = self.send(replay, target_net, update + 1, update, gen)

        def searched() -> dict:
            outs = [o for o in self.ray.get(refs) if o is not None]  # more actors than roots: some had none
            return {k: None if outs[0][k] is None else torch.cat([o[k] for o in outs]) for k in outs[0]}
        return idx, weights, plan, searched

    def close(self):
        for a in self.actors:
            self.ray.kill(a)
        if self.started_ray:
            self.ray.shutdown()
