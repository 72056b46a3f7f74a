"""Record a reference of the real CausalWorld simulator running OCRL's "target" task.

OCRL (github.com/jsikyoon/OCRL) builds its "cw-target" object-reaching task in
envs/cw_envs/target.py (CwTargetEnv, config cw-target-N4C4S1S1-hard): a
TriFinger robot whose finger 1 ("120") is driven by a 3-d action while the two
other fingers get a fixed command; 4 visual-only cubes (target blue,
distractors green/yellow/red) placed at random ("hard" mode); touching any
cube ends the episode, touching the blue one is a success.  This script runs
that exact environment, imported from an OCRL checkout, and saves one npz:

  A  held_*   24 episodes (seeds 0..23) of random targets held for 15 steps,
              60 steps at most: finger state, cubes, rewards, 64x64 frames
  B  full_frame  the raw 320x240 render of episode 0 at step 0
  C  random_* 200 episodes (seeds 1000..1199) of a uniform random policy
  D  vel_*    6000 steps of random actions (episode seeds 2000, 2001, ...):
              joint state before/after and the joint targets the action maps to
  E  step_*   full-range steps of one joint at a time from the raised pose: 30 steps at
              one end of its action range, then 30 at the other
  plus camera / version metadata and `notes` (JSON) describing the task.

It needs a side venv with CausalWorld (not torch / minizero), see
data/reference/README.md:

  ~/cwvenv/bin/python benchmarks/record_causalworld.py \
      --ocrl ~/OCRL --out data/reference/causalworld_target.npz
"""
import argparse
import json
import os
import sys
import time
import types
import warnings
from importlib.metadata import version

import numpy as np

warnings.filterwarnings("ignore")  # gym / pyparsing deprecation noise

# CausalWorld 1.2 predates numpy 1.24 and gym 0.25 API checks.
np.float, np.bool = float, bool
from causal_world.envs import CausalWorld  # noqa: E402

CausalWorld.observation_space = CausalWorld.action_space = None
import pybullet as p  # noqa: E402
from causal_world.configs.world_constants import WorldConstants  # noqa: E402

warnings.filterwarnings("ignore")  # again: gym resets the filters on import

# OCRL's configs/env/_cw_env_base.yaml overridden by cw-target-N4C4S1S1-hard.yaml
# (only the keys CwTargetEnv reads); built here instead of through hydra.
OCRL_CONFIG = dict(mode="hard", rew_type="sparse", target=["blue"],
                   COLORS=["blue", "green", "yellow", "red"], task="target",
                   num_stacked_obss=1)
MOVING = 1             # OCRL's SingleFingerReachTask._finger_idx
HOLD, CUT = 15, 60     # part A: steps per held target, steps recorded
FRAME_EVERY = 5        # part A: keep the 64x64 observation every 5 steps


def make_env(CwTargetEnv, seed, render):
    # render_mode "image" is what OCRL's image agents see; "state" runs the same
    # CausalWorld class and dynamics without calling the renderer each step.
    cfg = types.SimpleNamespace(render_mode="image" if render else "state", **OCRL_CONFIG)
    return CwTargetEnv(cfg, seed)


class Reader:
    """Reads the moving finger's state straight from pybullet (world frame)."""

    def __init__(self, env):
        self.cw = env.unwrapped
        self.cid = self.cw._pybullet_client_full_id
        self.joints = self.cw._revolute_joint_ids            # 9 pybullet joint ids
        self.tip = self.cw.finger_tip_ids[MOVING]             # "finger_tip_link_120"

    def joint_state(self):
        s = p.getJointStates(WorldConstants.ROBOT_ID, self.joints, physicsClientId=self.cid)
        return np.array([x[0] for x in s]), np.array([x[1] for x in s])

    def tip_position(self):
        # [0] = link COM, which CausalWorld uses; equals the link frame for the tip
        return np.array(p.getLinkState(WorldConstants.ROBOT_ID, self.tip,
                                       computeForwardKinematics=True,
                                       physicsClientId=self.cid)[0])

    def cubes(self):
        stage = self.cw._stage
        pos = [p.getBasePositionAndOrientation(stage.get_object(f"obj_{i}")._block_ids[0],
                                               physicsClientId=self.cid)[0] for i in range(4)]
        col = [stage.get_object_state(f"obj_{i}", "color") for i in range(4)]
        return np.array(pos), np.array(col), int(self.cw._task.target_obj.split("_")[1])

    def touched(self):
        """Index of the cube the tip touches under the task's rule, -1 if none."""
        tip = self.tip_position()
        for i, c in enumerate(self.cubes()[0]):
            if np.mean(np.abs(c - tip)) < self.cw._task._reach_threshold:
                return i
        return -1


def part_a(CwTargetEnv, n_ep=24):
    E, T, F = n_ep, CUT, CUT // FRAME_EVERY + 1
    nan = lambda *s: np.full(s, np.nan, np.float32)  # noqa: E731
    d = dict(held_actions=nan(E, T, 3), held_lengths=np.zeros(E, np.int64),
             held_done=np.zeros(E, bool), held_joint_positions=nan(E, T + 1, 3),
             held_joint_velocities=nan(E, T + 1, 3), held_tip_positions=nan(E, T + 1, 3),
             held_fixed_joint_positions=nan(E, T + 1, 6), held_cube_positions=nan(E, 4, 3),
             held_cube_colors=nan(E, 4, 3), held_target_index=np.zeros(E, np.int64),
             held_touched_index=np.full(E, -1, np.int64),
             held_success=np.zeros((E, T), bool), held_rewards=nan(E, T),
             held_frames=np.zeros((E, F, 64, 64, 3), np.uint8))
    mov = slice(3 * MOVING, 3 * MOVING + 3)
    fixed = [i for i in range(9) if not mov.start <= i < mov.stop]
    steps, t0 = 0, time.time()

    def log_state(e, t, r):
        q, qd = r.joint_state()
        d["held_joint_positions"][e, t] = q[mov]
        d["held_joint_velocities"][e, t] = qd[mov]
        d["held_fixed_joint_positions"][e, t] = q[fixed]
        d["held_tip_positions"][e, t] = r.tip_position()

    for e in range(E):
        env = make_env(CwTargetEnv, seed=e, render=True)
        r, rng = Reader(env), np.random.default_rng(e)
        obs = env.reset()
        if e == 0:
            full_frame = r.cw.render()  # the raw render OCRL's wrapper resizes to 64x64
        d["held_frames"][e, 0] = obs
        d["held_cube_positions"][e], d["held_cube_colors"][e], d["held_target_index"][e] = r.cubes()
        log_state(e, 0, r)
        for t in range(T):
            if t % HOLD == 0:
                a = rng.uniform(-1, 1, 3).astype(np.float32)
            obs, rew, done, info = env.step(a)
            steps += 1
            d["held_actions"][e, t], d["held_rewards"][e, t] = a, rew
            d["held_success"][e, t] = info["is_success"]
            log_state(e, t + 1, r)
            if (t + 1) % FRAME_EVERY == 0:
                d["held_frames"][e, (t + 1) // FRAME_EVERY] = obs
            if done:
                d["held_done"][e], d["held_touched_index"][e] = True, r.touched()
                break
        d["held_lengths"][e] = t + 1
        env.close()
    return d, full_frame, steps / (time.time() - t0)


def part_c(CwTargetEnv, seeds=range(1000, 1200)):
    lengths, success, timeouts = [], [], []
    steps, t0 = 0, time.time()
    for seed in seeds:
        env = make_env(CwTargetEnv, seed, render=False)
        r, rng = Reader(env), np.random.default_rng(seed)
        env.reset()
        done, n = False, 0
        while not done:
            _, rew, done, info = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
            n += 1
        steps += n
        lengths.append(n)
        success.append(info["is_success"])
        timeouts.append(r.touched() < 0)  # done without touching: the time limit
        env.close()
    return (dict(random_lengths=np.array(lengths), random_success=np.array(success),
                 random_timeouts=np.array(timeouts)), steps / (time.time() - t0))


def part_d(CwTargetEnv, n_steps=6000, first_seed=2000):
    cols = {k: [] for k in ["vel_joint_positions", "vel_joint_velocities", "vel_actions",
                            "vel_commanded_targets", "vel_joint_positions_next",
                            "vel_joint_velocities_next"]}
    mov = slice(3 * MOVING, 3 * MOVING + 3)
    seed, t0 = first_seed, time.time()
    while len(cols["vel_actions"]) < n_steps:
        env = make_env(CwTargetEnv, seed, render=False)
        r, rng = Reader(env), np.random.default_rng(seed)
        env.reset()
        done = False
        while not done and len(cols["vel_actions"]) < n_steps:
            q, qd = r.joint_state()
            a = rng.uniform(-1, 1, 3).astype(np.float32)
            _, _, done, _ = env.step(a)
            q2, qd2 = r.joint_state()
            for k, v in zip(cols, [q, qd, a, r.cw._robot._last_applied_joint_positions, q2, qd2]):
                cols[k].append(np.asarray(v)[mov] if len(v) == 9 else v)
        env.close()
        seed += 1
    out = {k: np.array(v, np.float32) for k, v in cols.items()}
    out["vel_episode_seeds"] = np.arange(first_seed, seed)
    return out, n_steps / (time.time() - t0)


def part_e(CwTargetEnv, hold=30):
    """Each joint of the moving finger stepped across its whole action range (-1 -> 1 and 1 -> -1), the other two
    held at the raised pose's action; the task's end (a touch) is ignored: the cubes do not collide."""
    raised = 2 * (np.array([-1.56, -0.08, -2.7]) - [-1.57, -1.2, -3.0]) / np.subtract([1.0, 1.57, 3.0],
                                                                                   [-1.57, -1.2, -3.0]) - 1
    actions, qs, qds = [], [], []
    mov = slice(3 * MOVING, 3 * MOVING + 3)
    for j in range(3):
        for start, end in ((-1.0, 1.0), (1.0, -1.0)):
            a0, a1 = raised.copy(), raised.copy()
            a0[j], a1[j] = start, end
            env = make_env(CwTargetEnv, 3000 + len(actions), render=False)
            r = Reader(env)
            env.reset()
            q, qd = r.joint_state()
            traj_q, traj_qd = [q[mov]], [qd[mov]]
            for t in range(2 * hold):
                env.step((a0 if t < hold else a1).astype(np.float32))
                q, qd = r.joint_state()
                traj_q.append(q[mov]), traj_qd.append(qd[mov])
            env.close()
            actions.append([a0, a1]), qs.append(traj_q), qds.append(traj_qd)
    return dict(step_actions=np.array(actions, np.float32), step_joint_positions=np.array(qs, np.float32),
                step_joint_velocities=np.array(qds, np.float32))


def describe(CwTargetEnv):
    """Values a re-implementer needs, read from the live env (seed 0, after reset)."""
    env = make_env(CwTargetEnv, 0, render=False)
    env.reset()
    cw, r = env.unwrapped, Reader(env)
    rob, acts = cw._robot, cw._robot._robot_actions
    names = {i: p.getJointInfo(1, i, physicsClientId=r.cid) for i in range(p.getNumJoints(1, physicsClientId=r.cid))}
    mov_ids = r.joints[3 * MOVING:3 * MOVING + 3]
    joints = []
    for j in mov_ids:
        ls = p.getLinkState(1, j, computeForwardKinematics=True, physicsClientId=r.cid)
        # pybullet's jointAxis is expressed in the child link's inertial frame -> use [1]
        rot = np.array(p.getMatrixFromQuaternion(ls[1])).reshape(3, 3)
        joints.append(dict(pybullet_joint_index=int(j), joint_name=names[j][1].decode(),
                           child_link=names[j][12].decode(),
                           world_position_at_reset=np.round(ls[4], 5).tolist(),
                           world_axis_at_reset=np.round(rot @ np.array(names[j][13]), 5).tolist(),
                           urdf_limits=[names[j][8], names[j][9]]))
    tip_ls = p.getLinkState(1, r.tip, computeForwardKinematics=True, physicsClientId=r.cid)
    wrapper = env
    while not hasattr(wrapper, "_JOINTS_RAISED_ACTION"):  # OCRL's SingleFingerCausalWorldWrapper
        wrapper = wrapper.env
    fixed_sent = list(wrapper._JOINTS_RAISED_ACTION)
    fixed_cmd = acts.denormalize_action(acts.clip_action(np.array(fixed_sent * 3)))[:3]
    notes = {
        "frames": "world frame = pybullet world (z up, floor plane at z=0, finger bases at z=0.34). "
                  "CausalWorld's own 'end_effector_positions' and cube 'cartesian_position' subtract "
                  f"FLOOR_HEIGHT={WorldConstants.FLOOR_HEIGHT} from z; all positions in this file are "
                  "raw pybullet world frame (the offset cancels in the touch rule).",
        "moving_finger": f"finger index {MOVING} of 3 (URDF suffix 120); its joints are entries "
                         f"{3 * MOVING}..{3 * MOVING + 2} of the 9-joint vector (upper, middle, lower)",
        "moving_joints": joints,
        "tip_link": dict(name=names[r.tip][12].decode(), pybullet_link_index=int(r.tip),
                         position_source="pybullet.getLinkState(robot, tip, computeForwardKinematics=True)[0] "
                                         "(link COM, as CausalWorld uses); equals the link frame [4]: "
                                         f"max diff {float(np.abs(np.subtract(tip_ls[0], tip_ls[4])).max()):.1e} m",
                         world_position_at_reset=np.round(tip_ls[0], 5).tolist()),
        "state_source": "joint positions/velocities from pybullet.getJointStates on CausalWorld's "
                        "_revolute_joint_ids; tip from getLinkState; cubes from getBasePositionAndOrientation",
        "action_mapping": dict(
            rule="a clipped to [-1,1]; q* = low + (a+1)/2*(high-low) (CausalWorld joint_positions mode, "
                 "normalize_actions=True); OCRL sends [fixed(3), a(3), fixed(3)] as float32",
            low=acts.joint_positions_lower_bounds[:3].tolist(),
            high=acts.joint_positions_upper_bounds[:3].tolist()),
        "fixed_fingers": dict(
            sent_action=fixed_sent,
            commanded_joint_targets=np.round(fixed_cmd, 5).tolist(),
            remark="OCRL sends the raised *joint angles* as *normalized* actions, so they are clipped "
                   "and denormalised: the fixed fingers are driven away from the raised reset pose "
                   "towards these targets (they move in the first steps)"),
        "reset_pose": dict(joint_positions=[-1.56, -0.08, -2.7] * 3, joint_velocities=0.0),
        "controller": dict(
            rule="every sim substep: tau = clip(Kp*(q*-q) - Kd*qd, +-tmax); tau -= Ks*qd; "
                 "tau = clip(tau, +-tmax); pybullet TORQUE_CONTROL (velocity motors disabled)",
            Kp=rob._position_gains[:3].tolist(), Kd=rob._velocity_gains[:3].tolist(),
            Ks=rob._safety_kd[:3].tolist(), tmax=rob._max_motor_torque),
        "link_dynamics": "changeDynamics on the 9 finger links: maxJointVelocity=1e3, jointDamping=0, "
                         "linearDamping=0.5, angularDamping=0.5, lateralFriction=0.1, restitution=0.8; "
                         "gravity (0,0,-9.81); URDF trifinger_edu.urdf, fixed base at origin, "
                         "URDF_USE_INERTIA_FROM_FILE|URDF_USE_SELF_COLLISION",
        "frame_skip": cw._skip_frame, "sim_dt": cw._simulation_time, "env_dt": cw.dt,
        "max_episode_length": cw._max_episode_length,
        "termination": "done if any of the 4 cubes is touched, or when episode_length > "
                       f"max_episode_length={cw._max_episode_length} (so a timeout episode has "
                       f"{cw._max_episode_length + 1} steps). Checked after each step.",
        "touch_rule": f"cube i touched iff mean(|tip_xyz - cube_centre_xyz|) < {cw._task._reach_threshold} "
                      "(mean over the 3 axes of the absolute difference, i.e. L1 < 0.063); "
                      "cubes are visual-only silhouettes (no collision), the tip passes into them",
        "reward": f"sparse: 1 if the target (blue) cube is touched, else 0, times env_dt -> {cw.dt} "
                  "per success step; OCRL info['is_success'] = reward > 0",
        "cube_sampling": "global np.random, seeded by np.random.seed(seed) in CwTargetEnv. Order at reset: "
                         "target index = randint(4); then per cube (rejection until no clash): "
                         "angle=U(-3.14, 3.14/4), radius=sqrt(U(0, 0.15^2)), x=r cos, y=r sin; clash with an "
                         "earlier cube if |dx|<=0.065 and |dy|<=0.065; then colours: target 'blue', each "
                         "distractor np.random.choice(COLORS) redrawn until != 'blue' (matplotlib to_rgb: "
                         "green=(0,0.502,0), yellow=(1,1,0), red=(1,0,0)); size 0.055; centre z = 0.0325 "
                         f"above the floor (world z {0.0325 + WorldConstants.FLOOR_HEIGHT}), rgba alpha 0.3",
        "recording": f"part A: held target actions drawn with np.random.default_rng(seed), new every {HOLD} "
                     f"steps, cut at {CUT} steps, frames every {FRAME_EVERY} steps; parts C/D: "
                     "default_rng(seed) per-step actions; every episode is the first episode of a fresh "
                     "CwTargetEnv(config, seed); C/D use render_mode='state' (same dynamics, no render)",
    }
    camera = dict(distance=cw._cam_dist, yaw=cw._cam_yaw, pitch=cw._cam_pitch, roll=0,
                  target=[0, 0, 0], up_axis=2, fov=60, near=0.1, far=100.0,
                  width=cw._render_width, height=cw._render_height,
                  renderer="getCameraImage ER_BULLET_HARDWARE_OPENGL on a DIRECT client (TinyRenderer)",
                  resize="PIL Image.resize((64, 64), Image.BILINEAR)",
                  view_matrix=list(cw.view_matrix), projection_matrix=list(cw.proj_matrix))
    env.close()
    return notes, camera


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ocrl", required=True, help="OCRL checkout (github.com/jsikyoon/OCRL)")
    ap.add_argument("--out", default="data/reference/causalworld_target.npz")
    args = ap.parse_args()
    # import only envs/cw_envs (envs/__init__ would pull the synthetic envs too)
    sys.path.insert(0, os.path.join(os.path.abspath(args.ocrl), "envs"))
    from cw_envs.target import CwTargetEnv

    t0 = time.time()
    notes, camera = describe(CwTargetEnv)
    held, full_frame, sps_a = part_a(CwTargetEnv)
    print(f"A: {time.time() - t0:.0f}s, {sps_a:.1f} steps/s with rendering", flush=True)
    rand, sps_c = part_c(CwTargetEnv)
    print(f"C: {time.time() - t0:.0f}s, {sps_c:.1f} steps/s without rendering", flush=True)
    vel, sps_d = part_d(CwTargetEnv)
    print(f"D: {time.time() - t0:.0f}s, {sps_d:.1f} steps/s", flush=True)
    steps = part_e(CwTargetEnv)
    print(f"E: {time.time() - t0:.0f}s", flush=True)

    # sanity: the 64x64 observation is the bilinear resize of the raw render
    from PIL import Image
    small = np.asarray(Image.fromarray(full_frame).resize((64, 64), Image.BILINEAR))
    notes["check_full_frame_resize_equals_held_frames_0_0"] = bool((small == held["held_frames"][0, 0]).all())
    notes["timing"] = dict(total_s=round(time.time() - t0, 1), steps_per_s_render=round(sps_a, 1),
                           steps_per_s_no_render=round(sps_c, 1))
    meta = dict(camera=json.dumps(camera), notes=json.dumps(notes, indent=1),
                causal_world_version=version("causal-world"), pybullet_version=version("pybullet"),
                pillow_version=version("pillow"), numpy_version=np.__version__)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    np.savez_compressed(args.out, **held, full_frame=full_frame, **rand, **vel, **steps, **meta)
    print(f"wrote {args.out}: {os.path.getsize(args.out) / 1e6:.2f} MB in {time.time() - t0:.0f}s")


if __name__ == "__main__":
    main()
