"""Could a reward head learn "this action touches the target" from a slot model's slots? (Object Reaching)

Object Reaching pays 1 for touching the blue cube, so the agent's reward model has to tell, from the slots of one
state and a candidate action, whether the action touches the target. This probe measures how well it could: one
state per layout (N layouts, after a random 1-40 step prefix that touched nothing), 24 candidate actions each
labelled by the true simulator (`ObjectReachingEnv.peek`; 16 uniform, 4 aimed at the target, 4 at random cubes).
A reward `GNNHead` (transition form, 128 wide) is fitted with BCE on 10 %, 30 % and all of 4/5 of the layouts and
scored on the other 1/5 by held-out AUC (0.5: no information). Inputs:
- slate: the slots of the SLATE checkpoint `--slate`, pre-initialised from the previous frame as the agent runs it;
  "slate, 2 frames" with the previous frame's slots first (--frame-stack 2);
- mask: ground-truth mask slots (--slots oracle); "mask and fingertip" with the fingertip's pixel as one more
  object (--slots oracle-tip), also with the previous frame's first;
- state: the simulator's object states (--slots state: fingertip, joint angles and velocities, cube centres and
  colours), also without the joint velocities (this frame, or the previous and this one).
--cache keeps the dataset so that inputs can be fitted one run at a time.

    python benchmarks/probe_reward.py --layouts 4000 --slate data/slots/ObjectReaching_slate.pt
    python benchmarks/probe_reward.py --layouts 4000 --cache scratch/reward_4000.pt --inputs state slate
"""
import argparse
import os
import time

import numpy as np
import torch

from minizero.config import SHIPPED_SLOTS
from minizero.selfplay import ORACLE_OBJECTS, oracle_slots, with_fingertip

INPUTS = ("mask", "mask and fingertip", "mask and fingertip, 2 frames", "slate", "slate, 2 frames", "state",
          "state without velocities", "state without velocities, 2 frames")
SHIPPED_SLATE = SHIPPED_SLOTS["ObjectReaching"]


def auc(pos: torch.Tensor, neg: torch.Tensor) -> float:
    """P(a positive scores above a negative), ties count half."""
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    d = pos[:, None] - neg[None]
    return float((d > 0).float().mean() + 0.5 * (d == 0).float().mean())



def reward_dataset(layouts: int, seed: int = 0, slate: str = SHIPPED_SLATE) -> dict:
    """The probe's data: per layout one state after a random prefix that touched nothing and each kind of input
    [layouts, objects or slots, D]: "mask" (--slots oracle, D 11), "mask and fingertip" (--slots oracle-tip; also
    2 frames), "slate" (the slots of the SLATE checkpoint `slate`,
    pre-initialised from the previous frame; "slate, 2 frames" with the previous frame's slots first), "state"
    (--slots state, D 14) and the state without its joint velocities (this frame, or the previous and this one).
    Per candidate action (24 per layout): the action [n, 3], whether it touches the target ("label") and its
    layout index ("layout")."""
    from minizero import envs as E
    from minizero.slots import SlotsExtractor
    env, rng = E.make_env("ObjectReaching").unwrapped, np.random.default_rng(seed)
    extractor = SlotsExtractor.from_checkpoint(slate, "cpu")
    torch.manual_seed(seed)  # the SLATE slots' initial sample
    out, n = {k: [] for k in INPUTS + ("action", "label", "layout")}, 0

    def frame():  # one render: the image, the object states and the mask slots (and with the fingertip)
        obs, info = env._observe(False)
        k, seg = ORACLE_OBJECTS["ObjectReaching"], info["segmentation"]
        mask = oracle_slots(obs[None], seg[None], k)[0]
        tip = oracle_slots(obs[None], with_fingertip(seg, info["fingertip_pixel"], k + 1)[None], k + 1)[0]
        return obs, torch.as_tensor(info["object_state"]), mask, tip

    while n < layouts:
        env.reset(seed=seed * 100_000 + n)
        if any(env._simulate(rng.uniform(-1, 1, 3))[2] for _ in range(int(rng.integers(1, 41)))):
            continue  # touched a cube: that episode is over; draw again
        prev_obs, prev_state, _, prev_tip = frame()
        if env._simulate(rng.uniform(-1, 1, 3))[2]:
            continue
        obs, state, mask, tip = frame()
        out["mask"].append(mask)
        out["mask and fingertip"].append(tip)
        out["mask and fingertip, 2 frames"].append(torch.cat([prev_tip, tip], -1))
        extractor.reset()
        prev_slate = extractor.step(prev_obs[None])[0]
        out["slate"].append(extractor.step(obs[None])[0])
        out["slate, 2 frames"].append(torch.cat([prev_slate, out["slate"][-1]], -1))
        out["state"].append(state)
        out["state without velocities"].append(state[:, :11])
        out["state without velocities, 2 frames"].append(torch.cat([prev_state[:, :11], state[:, :11]], -1))
        cands = list(rng.uniform(-1, 1, (16, 3)))
        for cube in [env._target] * 4 + list(rng.integers(0, 4, 4)):
            point = env._cube_pos[cube] + rng.uniform(-0.04, 0.04, 3)
            point[2] = max(point[2], 0.012)
            q = E.finger_ik(point, q0=env.joint_positions(), restarts=1, iters=30)
            cands.append(np.clip(E.joints_to_action(q), -1, 1))
        for a in cands:
            out["label"].append(float(env.peek(a)[1]))
        out["action"].append(torch.as_tensor(np.stack(cands), dtype=torch.float32))
        out["layout"] += [n] * len(cands)
        n += 1
    env.close()
    data = {k: torch.cat(v) if k == "action" else torch.stack(v) if torch.is_tensor(v[0]) else torch.tensor(v)
            for k, v in out.items()}
    return data | {"slate_checkpoint": slate}


def fit_reward_head(data: dict, key: str, share: float = 1.0, steps: int = 6000, seed: int = 0) -> dict:
    """Fit a reward GNNHead (BCE) on data[key] and the actions of `share` of the training layouts (layout % 5 != 4);
    held-out AUC on the layouts % 5 == 4."""
    from minizero.gnn import GNNHead
    X, A, y, layout = data[key].float(), data["action"], data["label"], data["layout"]  # X per layout, unscaled
    test = layout % 5 == 4
    train = torch.nonzero(~test & (layout % 100 < 100 * share))[:, 0]
    torch.manual_seed(seed)
    head = GNNHead(X.shape[-1], 128, 1, zero_init=False, action_dim=A.shape[-1])  # as wide as the agent's reward head
    opt = torch.optim.Adam(head.parameters(), 1e-3)
    for _ in range(steps):
        i = train[torch.randint(0, len(train), (256,))]
        loss = torch.nn.functional.binary_cross_entropy_with_logits(head(X[layout[i]], A[i])[:, 0], y[i])
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        score = torch.cat([head(X[layout[j:j + 4096]], A[j:j + 4096])[:, 0] for j in range(0, len(y), 4096)])
    pos, neg = test & (y == 1), test & (y == 0)
    return dict(train_positives=int(y[train].sum()), heldout_auc=auc(score[pos], score[neg]) if pos.any() else float("nan"))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--layouts", type=int, default=4000, help="states (one per layout), 24 candidate actions each")
    p.add_argument("--steps", type=int, default=6000, help="Adam steps per fit")
    p.add_argument("--cache", default="", help="keep the dataset in this .pt file and reuse it")
    p.add_argument("--slate", default=SHIPPED_SLATE, help="the SLATE checkpoint of the slate inputs")
    p.add_argument("--inputs", nargs="+", default=list(INPUTS), choices=INPUTS, help="the inputs to fit")
    a = p.parse_args()
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    if a.cache and os.path.exists(a.cache):
        data = torch.load(a.cache, weights_only=True)
        if (len(data["layout"]) != 24 * a.layouts or data.get("slate_checkpoint") != a.slate
                or set(data) != set(INPUTS + ("action", "label", "layout", "slate_checkpoint"))):
            raise SystemExit(f"--cache {a.cache} holds another dataset (layouts, inputs or --slate); delete it "
                             "or pass another path")
    else:
        data = reward_dataset(a.layouts, slate=a.slate)
        if a.cache:
            torch.save(data, a.cache + ".tmp")
            os.replace(a.cache + ".tmp", a.cache)
    print(f"{a.layouts} layouts, {len(data['label'])} candidates, {data['label'].mean():.4f} touch the target "
          f"({time.perf_counter() - t0:.0f} s)", flush=True)
    for key in a.inputs:
        fits = [fit_reward_head(data, key, share, a.steps) for share in (0.1, 0.3, 1.0)]
        print(f"  {key:34s} held-out AUC " + ", ".join(f"{f['heldout_auc']:.3f} ({f['train_positives']} positives)"
                                                   for f in fits), flush=True)


if __name__ == "__main__":
    main()
