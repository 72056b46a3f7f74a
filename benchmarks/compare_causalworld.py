"""Object Reaching beside the real CausalWorld: our scene measured against data/reference/causalworld_target.npz,
a recording of CausalWorld 1.2 running OCRL's target task (benchmarks/record_causalworld.py made it).

    python benchmarks/compare_causalworld.py                      # the table, ~2 min on one core
    python benchmarks/compare_causalworld.py --figure data/env_ObjectReaching_vs_causalworld.png

Rows: frames at the recorded states (mean abs difference per pixel, of 255), colour make-up (intersection of
8-bin-per-channel RGB histograms, ours against the recording and the recording against itself), the replay of the
recorded commands from the same pose (tip and joint errors, same episode end), finger speed (peak joint speed
after each new held target), full-range step responses, the random policy's outcome and episode lengths, and how
well pose + commanded target predict the joint velocity after a step (k-NN R^2). tests/test_causalworld.py holds
our scene to these.
"""
import argparse
import time

import numpy as np

import minizero.envs as E

REFERENCE = "data/reference/causalworld_target.npz"


def load_reference(path: str = REFERENCE) -> dict:
    return dict(np.load(path))


def reset_as_recorded(env: E.ObjectReachingEnv, ref: dict, e: int):
    """Reset `env` to episode e's cube layout of the recording (every episode starts from the raised pose)."""
    return env.reset(seed=e, options=dict(cube_positions=ref["held_cube_positions"][e],
                                          cube_colors=ref["held_cube_colors"][e], target=int(ref["held_target_index"][e])))


def recorded_joints(ref: dict, e: int, t: int) -> np.ndarray:
    """All 9 joint angles (fingers 0, 120, 240) of episode e after step t."""
    fixed = ref["held_fixed_joint_positions"][e, t]
    return np.concatenate([fixed[:3], ref["held_joint_positions"][e, t], fixed[3:]])


# ---------------------------------------------------------------- frames
def frames_at_recorded_states(env: E.ObjectReachingEnv, ref: dict, episodes=range(24)):
    """Our observation, OCRL's full-size path (env.ocrl_frame) and CausalWorld's frame at every recorded frame's
    state: three uint8 arrays [N, 64, 64, 3]."""
    ours, ocrl, theirs = [], [], []
    for e in episodes:
        reset_as_recorded(env, ref, e)
        for k in range(ref["held_frames"].shape[1]):
            t = 5 * k
            if t > ref["held_lengths"][e]:
                break
            env._sim.set_joints(recorded_joints(ref, e, t))
            ours.append(env._observe(False)[0]), ocrl.append(env.ocrl_frame()), theirs.append(ref["held_frames"][e, k])
    return np.array(ours), np.array(ocrl), np.array(theirs)


def colour_histogram(frames: np.ndarray, bins: int = 8) -> np.ndarray:
    """Normalised joint RGB histogram [bins^3] of uint8 frames [..., 3]."""
    idx = (frames.reshape(-1, 3).astype(np.int64) * bins) // 256                      # [P, 3] bin per channel
    h = np.bincount((idx[:, 0] * bins + idx[:, 1]) * bins + idx[:, 2], minlength=bins ** 3)
    return h / h.sum()


def histogram_intersection(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.minimum(colour_histogram(a), colour_histogram(b)).sum())


def random_frames(n: int, seed: int = 0) -> np.ndarray:
    """n frames of our env under the uniform random policy (every step's observation, resets included)."""
    return E.collect_frames("ObjectReaching", n, seed=seed, progress=False)["frames"]


# ---------------------------------------------------------------- motion
def replay(env: E.ObjectReachingEnv, ref: dict) -> dict:
    """The recorded commands of every episode, from its layout and pose: per-step tip error (m) and joint error
    (rad) of ours against CausalWorld's, and per episode the step it ended at (0 = not within the recording)."""
    tip_err, joint_err, ends = [], [], []
    for e in range(len(ref["held_lengths"])):
        reset_as_recorded(env, ref, e)
        end = 0
        for t in range(ref["held_lengths"][e]):
            *_, touched = env._simulate(ref["held_actions"][e, t])
            tip_err.append(np.linalg.norm(env.tip_position() - ref["held_tip_positions"][e, t + 1]))
            joint_err.append(np.abs(env.joint_positions() - ref["held_joint_positions"][e, t + 1]).max())
            if touched:
                end = t + 1
                break
        ends.append(end)
    recorded_ends = np.where(ref["held_done"], ref["held_lengths"], 0)
    return dict(tip_error=np.array(tip_err), joint_error=np.array(joint_err), ends=np.array(ends),
                recorded_ends=recorded_ends)


def peak_speeds(velocities: np.ndarray, lengths: np.ndarray, hold: int = 15) -> np.ndarray:
    """Peak |joint velocity| of the fastest joint in the `hold` steps after each new held target that the episode
    kept for all of them: velocities [E, T+1, 3] (index 0 before the first step)."""
    out = []
    for e, n in enumerate(lengths):
        for start in range(0, n - hold + 1, hold):
            out.append(np.abs(velocities[e, start + 1:start + hold + 1]).max())
    return np.array(out)


def replay_speeds(env: E.ObjectReachingEnv, ref: dict) -> np.ndarray:
    """Our joint velocities [E, 61, 3] under the recorded commands (NaN after the recorded end)."""
    vel = np.full(ref["held_joint_velocities"].shape, np.nan)
    for e in range(len(ref["held_lengths"])):
        reset_as_recorded(env, ref, e)
        vel[e, 0] = env._sim.joint_states()[1][3:6]
        for t in range(ref["held_lengths"][e]):
            env._simulate(ref["held_actions"][e, t])
            vel[e, t + 1] = env._sim.joint_states()[1][3:6]
    return vel


def step_responses(env: E.ObjectReachingEnv, ref: dict) -> tuple[np.ndarray, np.ndarray]:
    """The recorded full-range steps (part E) run on ours: joint angles and velocities [6, 61, 3]."""
    qs, qds = [], []
    far = np.full((4, 3), 5.0)                                   # cubes out of reach: nothing ends the run
    for a0, a1 in ref["step_actions"]:
        env.reset(seed=0, options=dict(cube_positions=far))
        q, qd = env._sim.joint_states()
        traj_q, traj_qd = [q[3:6]], [qd[3:6]]
        for t in range(ref["step_joint_positions"].shape[1] - 1):
            env._simulate(a0 if t < 30 else a1)
            q, qd = env._sim.joint_states()
            traj_q.append(q[3:6]), traj_qd.append(qd[3:6])
        qs.append(traj_q), qds.append(traj_qd)
    return np.array(qs), np.array(qds)


def settle_steps(q: np.ndarray, start: int = 30, tol: float = 0.05) -> int:
    """Env steps after `start` until every joint stays within tol rad of where it ends: q [T+1, 3]."""
    err = np.abs(q[start:] - q[-1]).max(1)                                           # [T+1-start]
    return int(np.nonzero(err >= tol)[0].max() + 1) if (err >= tol).any() else 0


# ---------------------------------------------------------------- random policy
def random_policy(episodes: int = 200, seed: int = 1000) -> dict:
    """Uniform random actions every step until the episode ends: success and length of each episode."""
    env = E.ObjectReachingEnv(segmentation=False)
    rng = np.random.default_rng(seed)
    lengths, success, timeouts = [], [], []
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        while True:
            _, hit, touched = env._simulate(rng.uniform(-1, 1, 3))
            if touched or env._t >= env.max_steps:
                break
        lengths.append(env._t), success.append(hit), timeouts.append(not touched)
    env.close()
    return dict(lengths=np.array(lengths), success=np.array(success), timeouts=np.array(timeouts))


def velocity_data(steps: int = 6000, seed: int = 2000) -> dict:
    """Pose, commanded target and the joint velocity after the step, for `steps` uniform random steps of ours."""
    env = E.ObjectReachingEnv(segmentation=False)
    rng = np.random.default_rng(seed)
    q, target, qd_next = [], [], []
    env.reset(seed=seed)
    while len(q) < steps:
        a = rng.uniform(-1, 1, 3)
        q.append(env.joint_positions()), target.append(E.action_to_joints(a))
        *_, touched = env._simulate(a)
        qd_next.append(env._sim.joint_states()[1][3:6])
        if touched or env._t >= env.max_steps:
            env.reset(seed=int(rng.integers(1 << 30)))
    env.close()
    return dict(q=np.array(q), target=np.array(target), qd_next=np.array(qd_next))


def knn_r2(x: np.ndarray, y: np.ndarray, k: int = 10, test: int = 1000) -> float:
    """R^2 (mean over the columns of y) of k-nearest-neighbour regression y ~ x, fit on all but the last `test`
    rows and scored on those; features standardised."""
    x = (x - x.mean(0)) / (x.std(0) + 1e-9)
    xtr, ytr, xte, yte = x[:-test], y[:-test], x[-test:], y[-test:]
    d = ((xte[:, None, :] - xtr[None, :, :]) ** 2).sum(-1)                            # [test, train]
    pred = ytr[np.argsort(d, axis=1)[:, :k]].mean(1)                                  # [test, dims]
    return float(np.mean(1 - ((yte - pred) ** 2).sum(0) / ((yte - yte.mean(0)) ** 2).sum(0)))


# ---------------------------------------------------------------- figure
def figure(env: E.ObjectReachingEnv, ref: dict, path: str):
    """CausalWorld's recorded frames beside ours at the same states, and the two 320x240 renders."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    picks = [(0, 0), (1, 2), (5, 3), (12, 6)]                                  # (episode, frame index)
    fig, ax = plt.subplots(2, len(picks) + 1, figsize=(2.2 * (len(picks) + 1) + 1.2, 4.8),
                           gridspec_kw=dict(width_ratios=[1] * len(picks) + [1.33]))
    for col, (e, k) in enumerate(picks):
        reset_as_recorded(env, ref, e)
        env._sim.set_joints(recorded_joints(ref, e, 5 * k))
        ax[0, col].imshow(ref["held_frames"][e, k]), ax[1, col].imshow(env._observe(False)[0])
        ax[0, col].set_title(f"episode {e}, step {5 * k}", fontsize=9)
    reset_as_recorded(env, ref, 0)
    ax[0, -1].imshow(ref["full_frame"]), ax[1, -1].imshow(env._sim.render(E.CAMERA_WH)[0])
    ax[0, -1].set_title("320x240 render", fontsize=9)
    ax[0, 0].set_ylabel("CausalWorld 1.2\n(OCRL's target task)"), ax[1, 0].set_ylabel("minizero")
    for a in ax.flat:
        a.set_xticks([]), a.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reference", default=REFERENCE)
    p.add_argument("--figure", default="", help="also draw the side-by-side frames to this PNG")
    args = p.parse_args()
    ref, env, t0 = load_reference(args.reference), E.ObjectReachingEnv(), time.time()
    rows = []

    ours, ocrl, theirs = frames_at_recorded_states(env, ref)
    mad = np.abs(ours.astype(float) - theirs).mean((1, 2, 3))
    rows.append(("frame at the recorded state, mean abs diff (of 255)", "0 (itself)",
                 f"{mad.mean():.2f} (max {mad.max():.2f}); OCRL's 320x240 path: "
                 f"{np.abs(ocrl.astype(float) - theirs).mean():.2f}"))
    frames = ref["held_frames"][np.arange(13)[None, :] * 5 <= ref["held_lengths"][:, None]]   # real frames only
    ours_random = random_frames(len(frames))
    rows.append(("colour make-up (8-bin RGB histogram intersection)",
                 f"{histogram_intersection(frames[0::2], frames[1::2]):.3f} (half against half)",
                 f"{histogram_intersection(ours_random, frames):.3f} (random-policy frames against it)"))

    rep = replay(env, ref)
    same_end = int((rep["ends"] == rep["recorded_ends"]).sum())
    rows.append(("replay of its 24 episodes' commands", "-",
                 f"tip within 10 mm at {np.mean(rep['tip_error'] < 0.01):.1%} of {len(rep['tip_error'])} steps "
                 f"(median {1e3 * np.median(rep['tip_error']):.1f} mm); joints median "
                 f"{np.median(rep['joint_error']):.4f} rad; same end in {same_end}/24"))
    cw_peak = peak_speeds(ref["held_joint_velocities"], ref["held_lengths"])
    our_peak = peak_speeds(replay_speeds(env, ref), ref["held_lengths"])
    rows.append(("fastest joint's peak speed after a new held target, median", f"{np.median(cw_peak):.1f} rad/s",
                 f"{np.median(our_peak):.1f} rad/s"))
    sq, sqd = step_responses(env, ref)
    for name, q, qd in (("CausalWorld", ref["step_joint_positions"], ref["step_joint_velocities"]),
                        ("ours", sq, sqd)):
        desc = ", ".join(f"j{i // 2 + 1}{'+-'[i % 2]}: {np.abs(qd[i, 31:]).max():.1f} rad/s, {settle_steps(q[i])} st"
                         for i in range(len(q)))
        rows.append((f"full-range steps ({name}): peak speed, settling steps", "", desc))
    rows.append(("full-range steps, joint angles ours - CausalWorld (median, max)", "",
                 f"{np.median(np.abs(sq - ref['step_joint_positions'])):.3f}, "
                 f"{np.abs(sq - ref['step_joint_positions']).max():.3f} rad"))

    rnd = random_policy()
    for label, d in (("CausalWorld", dict(lengths=ref["random_lengths"], success=ref["random_success"],
                                          timeouts=ref["random_timeouts"])), ("ours", rnd)):
        rows.append((f"random policy, 200 episodes ({label})", "",
                     f"success {d['success'].mean():.3f}; length median {np.median(d['lengths']):.1f}, max "
                     f"{d['lengths'].max()}; {int(d['timeouts'].sum())} time-outs"))
    vel = velocity_data()
    cw_r2 = knn_r2(np.hstack([ref["vel_joint_positions"], ref["vel_commanded_targets"]]),
                   ref["vel_joint_velocities_next"])
    our_r2 = knn_r2(np.hstack([vel["q"], vel["target"]]), vel["qd_next"])
    rows.append(("velocity predictability R^2 (pose + target -> velocity, k-NN, 6000 steps)", f"{cw_r2:.2f}",
                 f"{our_r2:.2f}"))
    print("| | CausalWorld (recorded) | ours |\n|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} |")
    print(f"\n({time.time() - t0:.0f} s)")
    if args.figure:
        figure(env, ref, args.figure)
        print(f"wrote {args.figure}")


if __name__ == "__main__":
    main()
