"""Self-play in Ray actors beside the learner, as EfficientZeroV2 lays out its workers: `train.py --workers N`.

Each actor owns `num_envs` envs, an observer (its own frozen slots extractor) and a copy of the net, and plays a
chunk of env steps per call with the weights it was sent. The learner keeps one call in flight per actor: when
one returns, its finished episodes go into the replay, the learner makes the updates the replay ratio owes, and
the actor gets its next call with the learner's current weights. Acting therefore runs while the learner learns,
at most one chunk ahead of it, and the replay ratio holds as in the single-process loop.

    pip install -r requirements-ray.txt
    python minizero/train.py --workers 1                       # learner + one actor: both cores of a laptop
    RAY_worker_niceness=0 ray start --head --num-cpus 2        # or a cluster: on the head machine,
    RAY_worker_niceness=0 ray start --address HEAD_IP:6379     # on each other machine (same repo, same paths),
    python minizero/train.py --workers 8 --ray-address auto    # then the run, from the head machine

`RayPlay.step` has `selfplay.SelfPlay.step`'s signature, so train.py's loop is the same with or without workers.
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


class RayPlay:
    """SelfPlay.step over cfg.workers Ray actors: each call waits for the first actor to finish its chunk, adds its
    episodes to the replay and sends it the next chunk with the net's current weights."""

    def __init__(self, cfg, net, seed_offset: int):
        import ray

        self.started_ray = not ray.is_initialized()
        if self.started_ray:  # a local Ray of our own, or the cluster at cfg.ray_address
            # Ray starts its workers at niceness 15, so on a busy machine the learner (0) starves the actors; a
            # cluster's own `ray start` reads the same variable: RAY_worker_niceness=0 ray start ...
            os.environ.setdefault("RAY_worker_niceness", "0")
            handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
            ray.init(address=cfg.ray_address or None, include_dashboard=False, log_to_driver=False,
                     num_cpus=None if cfg.ray_address else cfg.workers + 1)
            for s, handler in handlers.items():  # ray.init exits on SIGTERM; train.py saves first
                signal.signal(s, handler)
        self.ray, self.chunk = ray, chunk_steps(cfg)
        # the actors may start in another working directory (or machine): send them absolute paths
        sent = dataclasses.replace(cfg, workers=0, resume=False, slots_checkpoint=os.path.abspath(cfg.slots_checkpoint)
                                   if cfg.slots_checkpoint else "")
        actor = ray.remote(num_cpus=1)(Player)
        self.actors = [actor.remote(sent, net.config.to_dict(), seed_offset + w * cfg.num_envs)
                       for w in range(cfg.workers)]
        weights = self.weights(net)
        self.pending = {a.play_steps.remote(weights, self.chunk): a for a in self.actors}

    def weights(self, net):
        return self.ray.put({k: v.detach().cpu() for k, v in net.state_dict().items()})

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
        self.pending[actor.play_steps.remote(self.weights(net), self.chunk)] = actor
        return steps, finished

    def close(self):
        for a in self.actors:
            self.ray.kill(a)
        if self.started_ray:
            self.ray.shutdown()
