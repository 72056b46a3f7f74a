"""What limits ObjectReaching? One-step search with the true simulator, and what a run's model knows.

ObjectReaching's only reward is 1 for touching the blue cube; touching one of the three others first ends the
episode with 0. So a one-step search whose model knows two things, "this action touches the target" and "this one
touches a distractor", already plays well. Part 1 measures that ceiling with the true simulator
(`ObjectReachingEnv.peek`), on the evaluation episodes (seeds 10_000 + i), for M uniform candidate actions a step:
- random: one uniform action a step (the reference, 0.257 over 300 episodes in benchmarks/RESULTS.md);
- ik: straight to the target's inverse kinematics, through whatever lies on the way;
- hover: inverse kinematics to 9 cm above the target until the tip is there, then straight down (a scripted
  policy that needs only the target's position, no touch detection);
- greedy: a candidate that touches the target if there is one, else the first candidate;
- greedy-safe: the same, else a candidate that touches nothing.
Part 2 asks the same of a train.py checkpoint (--slots oracle, state or state-pose; one frame): for the same kind
of candidates it prints the model's predicted reward, value of the predicted next state and Q = r + discount * V,
per true outcome (target, distractor, nothing), how well Q ranks them (AUC), how many units of each head are ever
active over replay states (the heads sum ReLU units over slots), the return of "greedy on the model's Q", and what
self-play stored: how many episodes, how long, how many ended by a touch, how many steps paid, and the model's
predictions for its stored touches of the target, of a distractor and for other steps (fit on replay vs fresh);
--replay prints only those replay lines, for any ObjectReaching run (SLATE slots and EZ-V2's pixels too).
Part 3 (--touch-info N) asks whether the oracle slots hold the answer at all: N states with the fingertip put (by
inverse kinematics) at random points within 5 cm of the target cube's centre, labelled touching or not; a 2-layer
MLP fitted on 3/4 of them separates the rest by held-out AUC.
Part 4 (--settle N) measures how far one step gets: from N random poses it holds one random action and prints how
far (mean abs, cm) the fingertip still is from where the action's joint targets put it after 1..8 env steps.
Part 5 (--reward-info N) asks whether the model's own reward head could learn "this action touches the target"
from what each --slots kind shows: one state per layout (N layouts, after a random 1-40 step prefix), 24 candidate
actions labelled by the true simulator (16 uniform, 4 aimed at the target, 4 at random cubes); a reward GNNHead
(transition form, as --reward-from transition) is fitted on 10 %, 30 % and all of 4/5 of the layouts and scored on
the other 1/5 by AUC. Inputs: mask slots (--slots oracle), the same with the previous frame (--frame-stack 2),
the same with each mask pooled to 8x8 or 16x16 appended (the mask's shape, which shows the finger's pose; --slots
oracle-map; the 16x16 one also with the previous frame), a SLATE's slots (--slots learned; --slate, default the
shipped one; one frame or two) and the simulator's object states (--slots state), also without their joint
velocities (one frame or two). --cache keeps the dataset.

    python benchmarks/probe_reaching.py --planners --episodes 100
    python benchmarks/probe_reaching.py runs/OR_x/checkpoint.pt --episodes 30
    python benchmarks/probe_reaching.py runs/OR_x/checkpoint.pt --replay
    python benchmarks/probe_reaching.py --touch-info 8000
    python benchmarks/probe_reaching.py --settle 200 --reward-info 4000
    python benchmarks/probe_reaching.py --reward-info 4000 --cache scratch/reward_info_4000.pt --inputs slate state
    python benchmarks/probe_reaching.py --reward-info 4000 --slate runs/slots/x.pt --inputs slate "slate, 2 frames"
"""
import argparse
import os
import time

import numpy as np
import torch

from minizero.envs import make_env
from minizero.selfplay import ORACLE_OBJECTS, Observer, oracle_slots
from minizero.train import load_checkpoint
from minizero.worldmodel import load_net

OUTCOMES = ("nothing", "distractor", "target")


def outcome(env, action) -> int:
    """0 touches nothing, 1 a distractor, 2 the target (what env.step(action) would do)."""
    _, hit, touched = env.unwrapped.peek(action)
    return 2 if hit else 1 if touched else 0


def planner_action(name: str, env, rng, m: int) -> np.ndarray:
    u = env.unwrapped
    if name == "random":
        return rng.uniform(-1, 1, 3)
    if name in ("ik", "hover"):
        from minizero.envs import finger_ik, joints_to_action
        point = u._cube_pos[u._target].copy()
        above = point + [0.0, 0.0, 0.09]
        if name == "hover" and np.abs(u.tip_position()[:2] - above[:2]).max() > 0.01:
            point = above  # not yet over the target: get there first, high above every cube
        return joints_to_action(finger_ik(point, q0=u.joint_positions()))
    cands = rng.uniform(-1, 1, (m, 3))
    res = [outcome(env, a) for a in cands]
    pick = [i for i, o in enumerate(res) if o == 2] or ([i for i, o in enumerate(res) if o == 0]
                                                        if name == "greedy-safe" else [])
    return cands[pick[0] if pick else 0]


def play(choose, episodes: int) -> dict:
    """Success rate and mean length over the evaluation episodes of a policy choose(env, obs, info) -> action."""
    env, success, lengths = make_env("ObjectReaching"), 0, []
    for ep in range(episodes):
        obs, info = env.reset(seed=10_000 + ep)
        for t in range(1, 126):
            obs, _, term, trunc, info = env.step(np.asarray(choose(env, obs, info), dtype=np.float32))
            if term or trunc:
                break
        success, lengths = success + info["is_success"], lengths + [t]
    env.close()
    return dict(success=success / episodes, mean_length=float(np.mean(lengths)))


def auc(pos: torch.Tensor, neg: torch.Tensor) -> float:
    """P(a positive scores above a negative), ties count half."""
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    d = pos[:, None] - neg[None]
    return float((d > 0).float().mean() + 0.5 * (d == 0).float().mean())


def replay_episodes(R: dict, num_unroll: int = 5, alpha: float = 0.6) -> dict:
    """What self-play stored: episodes, their mean length in steps, the share that ended by a touch (termination,
    not the time limit), the transitions that paid, and the unrolls that contain a paid step: their share of the
    rows an unroll can start from and of the sampling mass (priority ** alpha). R: a train.py checkpoint's replay."""
    n, end = R["size"], R["episode_end"][:R["size"]]
    ends = torch.unique(end)  # each episode's final row, in order
    lengths = ends - torch.cat([torch.tensor([-1]), ends[:-1]]) - 1
    paid = R["reward"][:n] > 0
    rows = torch.arange(n)
    starts = rows[rows < end]  # rows that took an action: an unroll can start there
    covers = torch.zeros(len(starts), dtype=torch.bool)
    for k in range(num_unroll):  # the unroll from row i learns the rewards of rows i .. i + num_unroll - 1
        j = starts + k
        covers |= (j < end[starts]) & paid[j.clamp(max=n - 1)]
    mass = R["priority"][starts].clamp_min(0) ** alpha
    return {"episodes": len(ends), "mean_length": lengths.float().mean().item(),
            "ended_by_touch": R["terminated"][ends].float().mean().item(), "rewarded": int(paid.sum()),
            "paid_unrolls": covers.float().mean().item(), "paid_mass": (mass[covers].sum() / mass.sum()).item()}


@torch.no_grad()
def replay_fit(net, R: dict, discount: float, n_mid: int = 2000) -> dict:
    """What the model predicts for the steps self-play stored, beside part 2's fresh episodes: mean V(s), r_hat,
    V(s') and Q = r_hat + discount * V(s') of the stored action, for episodes' last steps that touched the target or
    a distractor and for up to n_mid other steps. A head that scores its stored touches well but fresh ones badly
    has memorised a few examples rather than learned which cube pays."""
    n, end = R["size"], R["episode_end"][:R["size"]]
    rows = torch.arange(n)
    rows = rows[rows < end]  # rows that took an action
    last = rows[rows == end[rows] - 1]
    mid = rows[rows < end[rows] - 1]
    paid, touched = R["reward"][last] > 0, R["terminated"][last]  # terminated: the episode ended by a touch
    groups = {"target": last[paid], "distractor": last[touched & ~paid],
              "other": mid[torch.randperm(len(mid), generator=torch.Generator().manual_seed(0))[:n_mid]]}
    out = {}
    for name, r in groups.items():
        if not len(r):
            continue
        root = net.initial_inference(R["obs"][r])
        nxt = net.recurrent_inference(root.state, R["action"][r])
        out[name] = {"n": len(r), "v": root.value.mean().item(), "r": nxt.reward.mean().item(),
                     "v_next": nxt.value.mean().item(), "q": (nxt.reward + discount * nxt.value).mean().item()}
    return out


def print_replay(net, cfg, path: str):
    """The replay lines of part 2 (replay_episodes, replay_fit); --replay prints them for any ObjectReaching run."""
    R = load_checkpoint(path)["replay"]
    e = replay_episodes(R, cfg.num_unroll, cfg.priority_alpha)
    print(f"  self-play's replay: {e['episodes']} episodes, {e['mean_length']:.1f} steps each on average, "
          f"{e['ended_by_touch']:.2f} of them ended by a touch, {e['rewarded']} transitions paid; unrolls with a paid "
          f"step: {e['paid_unrolls']:.4f} of the rows, {e['paid_mass']:.4f} of the sampling mass")
    label = {"target": "last steps that touched the target", "distractor": "last steps that touched a distractor",
             "other": "other steps"}
    net.eval()
    for name, f in replay_fit(net, R, cfg.discount).items():
        print(f"  its stored {label[name]:36s} "
              f"{f['n']:6d}: r_hat {f['r']:+.3f}  V(s) {f['v']:+.3f}  V(s' model) {f['v_next']:+.3f}  Q {f['q']:+.3f}")


@torch.no_grad()
def alive_units(net, path: str, n: int = 512) -> dict:
    """Head units (the ReLU'd node outputs summed over slots) active on at least one of n replay states."""
    R = load_checkpoint(path)["replay"]
    x = R["obs"][torch.randint(0, R["size"], (n,), generator=torch.Generator().manual_seed(0))]
    out = {}
    for name in ("reward_head", "value_head", "policy_head"):
        head = getattr(net, name)
        if name == "reward_head" and net.config.reward_from == "transition":
            continue  # needs actions; the next-state reward head reads slots alone
        pre = head.gnn(x)  # [n, K, width]
        out[name] = f"{int((pre > 0).flatten(0, 1).any(0).sum())}/{pre.shape[-1]}"
    return out


@torch.no_grad()
def probe_model(path: str, episodes: int, m: int):
    net, cfg, counters = load_net(path)
    if cfg.env != "ObjectReaching" or cfg.slots not in ("oracle", "state", "state-pose"):
        raise SystemExit(f"{path}: this probe reads the simulator's slots, so it needs an ObjectReaching run with "
                         f"--slots oracle, state or state-pose")
    if cfg.frame_stack != 1:
        raise SystemExit(f"{path}: this probe shows the net one frame; the run stacks --frame-stack {cfg.frame_stack}")
    net.eval()
    observer = Observer(cfg, torch.device("cpu"))  # one frame of these kinds keeps no state between steps
    rng, stats = np.random.default_rng(0), {k: [] for k in ("label", "r", "v", "q")}

    def choose(env, obs, info):  # greedy on the model's Q over m uniform candidates; logs the truth beside it
        x = observer(obs[None], np.asarray(info[observer.info_key])[None])
        cands = torch.tensor(rng.uniform(-1, 1, (m, 3)), dtype=torch.float32)
        root = net.initial_inference(x)
        out = net.recurrent_inference(root.state.expand(m, *root.state.shape[1:]), cands)
        q = out.reward + cfg.discount * out.value
        stats["label"].append(torch.tensor([outcome(env, a.numpy()) for a in cands]))
        stats["r"].append(out.reward), stats["v"].append(out.value), stats["q"].append(q)
        return cands[int(q.argmax())].numpy()

    result = play(choose, episodes)
    s = {k: torch.cat(v) for k, v in stats.items()}
    lab = s["label"]
    print(f"{path} ({counters['env_steps']} env steps, {counters['updates']} updates): greedy on the model's Q "
          f"succeeds {result['success']:.2f}; head units ever active {alive_units(net, path)}")
    print_replay(net, cfg, path)
    for i, name in enumerate(OUTCOMES):
        sel = lab == i
        print(f"  touches {name:10s} {int(sel.sum()):6d} candidates: r_hat {s['r'][sel].mean():+.3f}  "
              f"V(s' model) {s['v'][sel].mean():+.3f}  Q {s['q'][sel].mean():+.3f}")
    print(f"  AUC target > others by Q {auc(s['q'][lab == 2], s['q'][lab != 2]):.3f} (by r_hat "
          f"{auc(s['r'][lab == 2], s['r'][lab != 2]):.3f}); nothing > distractor by Q "
          f"{auc(s['q'][lab == 0], s['q'][lab == 1]):.3f}; std of r_hat {s['r'].std():.4f}, of V {s['v'].std():.4f}")


def touch_information(n: int, seed: int = 0, steps: int = 4000) -> dict:
    """Part 3: held-out AUC of an MLP telling touching from not-touching states, from their oracle slots."""
    from minizero import envs as E
    env, rng = E.make_env("ObjectReaching").unwrapped, np.random.default_rng(seed)
    X, Y = [], []
    for i in range(n):
        if i % 4 == 0:
            env.reset(seed=int(rng.integers(2**31)))
        centre = env._cube_pos[env._target]
        point = centre + rng.uniform(-0.05, 0.05, 3)
        point[2] = max(point[2], 0.012)  # not below the floor
        env.set_joint_positions(E.finger_ik(point, restarts=2, iters=30, seed=i))
        obs, info = env._observe(False)
        X.append(oracle_slots(obs[None], info["segmentation"][None], ORACLE_OBJECTS["ObjectReaching"])[0].flatten())
        Y.append(float(np.abs(env.tip_position() - centre).mean() < E.REACH_THRESHOLD))
    env.close()
    X, Y, cut = torch.stack(X), torch.tensor(Y), 3 * n // 4
    X = (X - X[:cut].mean(0)) / (X[:cut].std(0) + 1e-6)
    torch.manual_seed(seed)
    mlp = torch.nn.Sequential(torch.nn.Linear(X.shape[1], 256), torch.nn.ReLU(), torch.nn.Linear(256, 256),
                              torch.nn.ReLU(), torch.nn.Linear(256, 1))
    opt = torch.optim.Adam(mlp.parameters(), 1e-3)
    for _ in range(steps):
        i = torch.randint(0, cut, (256,))
        loss = torch.nn.functional.binary_cross_entropy_with_logits(mlp(X[i])[:, 0], Y[i])
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        score, y = mlp(X[cut:])[:, 0], Y[cut:]
    return dict(states=n, touching=float(Y.mean()), train_loss=loss.item(), heldout_auc=auc(score[y == 1], score[y == 0]))


def settling(starts: int, steps: int = 8, seed: int = 0) -> np.ndarray:
    """Part 4: [starts, steps] mean-abs distance (m) of the fingertip from where one held action's joint targets
    put it, after 1..steps env steps, each start a random pose (0-4 random steps after a reset)."""
    from minizero import envs as E
    env, rng = E.make_env("ObjectReaching").unwrapped, np.random.default_rng(seed)
    err = np.zeros((starts, steps))
    for n in range(starts):
        env.reset(seed=seed * 100_000 + n)
        for _ in range(int(rng.integers(0, 5))):
            env._simulate(rng.uniform(-1, 1, 3))
        a = rng.uniform(-1, 1, 3)
        goal = E.fingertip_position(E.action_to_joints(a))
        for k in range(steps):
            env._simulate(a)
            err[n, k] = np.abs(env.tip_position() - goal).mean()
    env.close()
    return err


INPUTS = ("mask", "mask, 2 frames", "mask + 8x8 map", "mask + 16x16 map", "mask + 16x16 map, 2 frames", "slate",
          "slate, 2 frames", "state", "state without velocities", "state without velocities, 2 frames")
SHIPPED_SLATE = "data/slots/ObjectReaching-causalworld_slate.pt"


def reward_dataset(layouts: int, seed: int = 0, slate: str = SHIPPED_SLATE) -> dict:
    """Part 5's data: per layout one state after a random prefix that touched nothing and each kind of input
    [layouts, 5 or 6, D]: "mask" (--slots oracle, D 11), "mask, 2 frames" (oldest first), "mask + GxG map" (the
    masks pooled to G x G appended; --slots oracle-map), "slate" (the slots of the SLATE checkpoint `slate`,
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

    def frame():  # one render: the image, the object states and the mask slots without / with 8x8 and 16x16 maps
        obs, info = env._observe(False)
        seg, n_obj = info["segmentation"][None], ORACLE_OBJECTS["ObjectReaching"]
        slots = {g: oracle_slots(obs[None], seg, n_obj, g)[0] for g in (0, 8, 16)}
        return obs, torch.as_tensor(info["object_state"]), slots

    while n < layouts:
        env.reset(seed=seed * 100_000 + n)
        if any(env._simulate(rng.uniform(-1, 1, 3))[2] for _ in range(int(rng.integers(1, 41)))):
            continue  # touched a cube: that episode is over; draw again
        prev_obs, prev_state, prev = frame()
        if env._simulate(rng.uniform(-1, 1, 3))[2]:
            continue
        obs, state, x = frame()
        out["mask"].append(x[0])
        out["mask, 2 frames"].append(torch.cat([prev[0], x[0]], -1))
        out["mask + 8x8 map"].append(x[8])
        out["mask + 16x16 map"].append(x[16])
        out["mask + 16x16 map, 2 frames"].append(torch.cat([prev[16], x[16]], -1))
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
    head = GNNHead(X.shape[-1], 128, 1, zero_init=False, action_dim=A.shape[-1], width=128)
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
    p.add_argument("checkpoints", nargs="*",
                   help="train.py checkpoints (ObjectReaching; --slots oracle, state or state-pose)")
    p.add_argument("--replay", action="store_true",
                   help="part 2's replay lines only, for any ObjectReaching train.py run (image slots, EZ-V2 too)")
    p.add_argument("--planners", action="store_true", help="part 1: the true-simulator planners")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--candidates", type=int, default=16, help="uniform candidate actions per step")
    p.add_argument("--touch-info", type=int, default=0, help="part 3 on this many states")
    p.add_argument("--settle", type=int, default=0, help="part 4 from this many starts")
    p.add_argument("--reward-info", type=int, default=0, help="part 5 on this many layouts")
    p.add_argument("--steps", type=int, default=6000, help="part 5: Adam steps per fit")
    p.add_argument("--cache", default="", help="part 5: keep the dataset in this .pt file and reuse it")
    p.add_argument("--slate", default=SHIPPED_SLATE, help="part 5: the SLATE checkpoint of the slate inputs")
    p.add_argument("--inputs", nargs="+", default=list(INPUTS), choices=INPUTS, help="part 5: the inputs to fit")
    a = p.parse_args()
    torch.set_num_threads(1)
    if a.planners:
        for name in ("random", "ik", "hover", "greedy", "greedy-safe"):
            rng, t0 = np.random.default_rng(0), time.perf_counter()
            r = play(lambda env, obs, info: planner_action(name, env, rng, a.candidates), a.episodes)
            print(f"{name:12s} success {r['success']:.2f}  mean length {r['mean_length']:5.1f}  "
                  f"({a.episodes} episodes, {a.candidates} candidates, {time.perf_counter() - t0:.0f} s)", flush=True)
    for path in a.checkpoints:
        if a.replay:
            net, cfg, counters = load_net(path)
            if cfg.env != "ObjectReaching":
                raise SystemExit(f"{path}: --replay reads ObjectReaching runs (touches, target), not {cfg.env}")
            print(f"{path} ({counters['env_steps']} env steps, {counters['updates']} updates):")
            print_replay(net, cfg, path)
        else:
            probe_model(path, a.episodes, a.candidates)
    if a.touch_info:
        r = touch_information(a.touch_info)
        print(f"touch from oracle slots: {r['states']} states, {r['touching']:.2f} touching; MLP train loss "
              f"{r['train_loss']:.3f}, held-out AUC {r['heldout_auc']:.3f}")
    if a.settle:
        err = settling(a.settle)
        print(f"after 1..{err.shape[1]} steps of one held action ({a.settle} starts): tip from its joint targets' "
              f"position, median {np.round(100 * np.median(err, 0), 1).tolist()} cm; within 2.1 cm "
              f"{np.round((err < 0.021).mean(0), 2).tolist()}")
    if a.reward_info:
        t0 = time.perf_counter()
        if a.cache and os.path.exists(a.cache):
            data = torch.load(a.cache, weights_only=True)
            if (len(data["layout"]) != 24 * a.reward_info or data.get("slate_checkpoint") != a.slate
                    or set(data) != set(INPUTS + ("action", "label", "layout", "slate_checkpoint"))):
                raise ValueError(f"--cache {a.cache} holds another dataset (layouts, inputs or --slate); delete it "
                                 "or pass another path")
        else:
            data = reward_dataset(a.reward_info, slate=a.slate)
            if a.cache:
                torch.save(data, a.cache + ".tmp")
                os.replace(a.cache + ".tmp", a.cache)
        print(f"reward info: {a.reward_info} layouts, {len(data['label'])} candidates, {data['label'].mean():.4f} "
              f"touch the target ({time.perf_counter() - t0:.0f} s)", flush=True)
        for key in a.inputs:
            fits = [fit_reward_head(data, key, share, a.steps) for share in (0.1, 0.3, 1.0)]
            print(f"  {key:17s} held-out AUC " + ", ".join(f"{f['heldout_auc']:.3f} ({f['train_positives']} positives)"
                                                      for f in fits), flush=True)


if __name__ == "__main__":
    main()
