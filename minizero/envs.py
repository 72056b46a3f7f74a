"""Environments of ObjectZero (paper §5): Object Reaching, Block Lifting, Shapes2D Navigation5x5.

All three are gymnasium envs with pixels in: observation uint8 [H, W, 3] (64x64 by default, `size=`),
and the simulator's ground-truth object masks in info["segmentation"] (uint8 [H, W]: 0 = background,
one id >= 1 per object, the robot counts as an object), so object discovery can be scored by FG-ARI
(§3). info["is_success"] says whether the task is solved; info["object_state"] (Object Reaching, Block Lifting) holds
each masked object's simulator state, one row per object, for the learner's state diagnostic.

  ObjectReaching  CausalWorld's TriFinger (pybullet): its moving finger must touch the blue cube among 3
                  distractor cubes, Box(3) joint-position targets, 125 steps. Its scene is minizero/reaching.py
                  (the robot: minizero/finger.py); both are re-exported here (envs.ObjectReachingEnv, ...).
  BlockLifting    robosuite Lift, Panda, dense shaped reward, OSC_POSITION, 20 Hz, 125 steps, Box(4).
  Shapes2D        ROCA's Navigation5x5: push 4 shapes into a fixed goal shape, Discrete(16), 100 steps.

Run:
    python minizero/envs.py collect --env ObjectReaching --frames 20000 --out data/frames/reach.npz
    python minizero/envs.py show --env BlockLifting --out data/env_BlockLifting.png  # frame + mask
In code: `make_env("Shapes2D")`, or `gymnasium.make("minizero/Shapes2D-v0")` after `import minizero.envs`.
"""
import os

# MuJoCo picks its GL backend when first imported, so this must run before anything imports mujoco or
# robosuite. EGL and OSMesa both work here in software (Mesa llvmpipe); EGL measured 5-20% faster
# (benchmarks/RESULTS.md) and uses the GPU where there is one. Set MUJOCO_GL=osmesa to override.
os.environ.setdefault("MUJOCO_GL", "egl")

import argparse
import atexit
import logging
import weakref

import gymnasium as gym
import numpy as np
from gymnasium import spaces

# The finger's model and Object Reaching's scene, re-exported here: envs.finger_ik, envs.ObjectReachingEnv, ...
from minizero.finger import (FINGERS, JOINT_HIGH, JOINT_LOW, JOINTS_HELD, JOINTS_RAISED,  # noqa: F401
                             MOVING_FINGER, action_to_joints, finger_ik, fingertip_position, joints_to_action,
                             pd_torque)
from minizero.reaching import (CAMERA, CAMERA_WH, COLORS, CUBE_ANGLES, CUBE_GAP, CUBE_MAX_RADIUS,  # noqa: F401
                               CUBE_SIZE, CUBE_Z, RANDOMIZE_COLORS, REACH_THRESHOLD, SEG_FINGER, SEG_FIRST_CUBE,
                               SEG_FIXED, TARGET_COLOR, ObjectReachingEnv, camera_pixels, check_box_action,
                               sample_cube_positions)

# What an env's frames look like, where it has changed: slot checkpoints record it, and a slot model pretrained on
# another look is refused (slots.load_checkpoint). Object Reaching was a scene of our own (grey floor, one two-grey
# finger, no arena) before it became CausalWorld's.
SCENES = {"ObjectReaching": "causalworld"}


# ============================== Block Lifting (robosuite Lift) ==============================
# Our camera: robosuite's "frontview" moved closer so gripper and cube fill a 64x64 frame (the stock
# frontview shows the cube as ~2 pixels). Visual presets, timed in benchmarks/RESULTS.md:
#   "faithful"  robosuite's look: visual meshes (168k triangles), 4x MSAA, reflections, skybox
#   "fast"      the same meshes without MSAA / reflections / skybox (looks the same at 64 px)
#   "lowpoly"   arm and mount drawn with their collision meshes (grey), gripper and cube as in "fast"
# Default "lowpoly": 54 env steps/s at 64 px against 22 ("fast") and 11 ("faithful"); 2 loaded CPU cores.
LIFT_CAMERA_EYE, LIFT_CAMERA_TARGET, LIFT_CAMERA_FOVY = (0.42, -0.12, 1.12), (-0.06, 0.0, 0.92), 42.0
LIFT_VISUALS = ("faithful", "fast", "lowpoly")
# BlockLiftingEnv(randomize_scene=True), slot-pretraining frames only, as the Lift dataset of ROCA's authors' code
# varies its scene: the cube anywhere in view (theirs: +-0.25 m under the stock camera's wider view; ours sees +-0.15),
# any yaw, the arm's joints uniform within +-0.5 rad of their rest pose; collect_frames(randomize_scene=True) also
# cuts the episodes to 10 frames (horizon LIFT_SCENE_HORIZON), as theirs are.
LIFT_SCENE_RANGE, LIFT_SCENE_JOINT_NOISE, LIFT_SCENE_HORIZON = 0.15, 0.5, 9


class BlockLiftingEnv(gym.Env):
    """robosuite Lift (Panda, dense reward, OSC_POSITION, 20 Hz, 125 steps) behind the gymnasium API."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, size: int = 64, visuals: str = "lowpoly", segmentation: bool = True, horizon: int = 125,
                 render_mode: str | None = None, randomize_scene: bool = False):
        """randomize_scene: the cube's placement and the arm's starting pose varied (LIFT_SCENE_*), for
        slot-pretraining frames only."""
        if visuals not in LIFT_VISUALS:
            raise ValueError(f"visuals={visuals!r}; expected one of {LIFT_VISUALS}")
        if size < 1 or horizon < 1:
            raise ValueError(f"size={size}, horizon={horizon}: each must be >= 1")
        import mujoco
        import robosuite
        from robosuite.controllers import load_part_controller_config
        from robosuite.controllers.composite.composite_controller_factory import refactor_composite_controller_config
        from robosuite.utils.log_utils import ROBOSUITE_DEFAULT_LOGGER
        ROBOSUITE_DEFAULT_LOGGER.setLevel(logging.WARNING)  # not one "Loading controller configuration" line per env
        self._mj, self.size, self.segmentation, self.render_mode = mujoco, size, segmentation, render_mode
        controller = refactor_composite_controller_config(
            load_part_controller_config(default_controller="OSC_POSITION"), "Panda", ["right"])
        # Cameras are rendered by us (mujoco.Renderer), so robosuite computes no image observables.
        self._env = robosuite.make(
            "Lift", robots="Panda", controller_configs=controller, reward_shaping=True, horizon=horizon,
            control_freq=20, hard_reset=False, has_renderer=False, has_offscreen_renderer=False,
            use_camera_obs=False, use_object_obs=False, ignore_done=False)
        if randomize_scene:  # hard_reset=False keeps the sampler and the noise across resets
            sampler = self._env.placement_initializer
            sampler.x_range = sampler.y_range = [-LIFT_SCENE_RANGE, LIFT_SCENE_RANGE]
            self._env.robots[0].initialization_noise = {"magnitude": LIFT_SCENE_JOINT_NOISE, "type": "uniform"}
        self._env.reset()
        m, self._data = self._env.sim.model._model, self._env.sim.data._data
        low, high = self._env.action_spec
        self.action_space = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        self.observation_space = spaces.Box(0, 255, (size, size, 3), np.uint8)
        # segmentation ids: robot (arm, gripper, mount) 1, cube 2
        geom_ids = self._env.model.instances_to_ids
        self._seg_lut = np.zeros(m.ngeom + 1, dtype=np.uint8)
        for name, ids in geom_ids.items():
            self._seg_lut[np.array(ids["geom"]) + 1] = 2 if name == "cube" else 1
        cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "frontview")
        eye, target = np.array(LIFT_CAMERA_EYE), np.array(LIFT_CAMERA_TARGET)
        z = (eye - target) / np.linalg.norm(eye - target)      # MuJoCo cameras look along their -z axis
        x = np.cross([0.0, 0.0, 1.0], z)
        x /= np.linalg.norm(x)
        mujoco.mju_mat2Quat(m.cam_quat[cam], np.stack([x, np.cross(z, x), z], 1).flatten())
        m.cam_pos[cam], m.cam_fovy[cam] = eye, LIFT_CAMERA_FOVY
        mujoco.mj_forward(m, self._data)
        self._scene_option = mujoco.MjvOption()
        self._scene_option.geomgroup[0] = 0    # hide collision geoms (robosuite's cameras hide them too)
        self._scene_option.sitegroup[:] = 0    # and the grip-site markers robosuite shows when no renderer is set
        if visuals == "lowpoly":
            gripper = set(geom_ids["PandaGripper0_right"]["geom"])
            for name, ids in geom_ids.items():
                for g in ids["geom"]:
                    if name == "cube" or g in gripper:
                        continue
                    if m.geom_group[g] == 1:
                        m.geom_group[g] = 3                            # hidden group: detailed visual mesh
                    elif m.geom_group[g] == 0:
                        m.geom_group[g], m.geom_rgba[g] = 2, (0.82, 0.82, 0.84, 1.0)  # shown: collision mesh
        if visuals != "faithful":
            m.vis.quality.offsamples = 0
        self._renderer = mujoco.Renderer(m, size, size)
        # Close before MuJoCo's own exit hook tears EGL down, which would print errors for open renderers.
        atexit.register(lambda ref=weakref.ref(self): ref() is not None and ref().close())
        if visuals != "faithful":
            for flag in ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX"):
                self._renderer.scene.flags[getattr(mujoco.mjtRndFlag, flag)] = 0
        self._last = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:  # reseed robosuite's generator in place: robot noise and cube placement use it
            self._env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
        self._env.reset()
        return self._observe()

    def step(self, action):
        a = check_box_action(action, self.action_space.shape[0])
        _, reward, done, _ = self._env.step(a)   # robosuite's done = horizon reached
        obs, info = self._observe()
        return obs, float(reward), False, bool(done), info

    def _observe(self):
        r, mj = self._renderer, self._mj
        r.update_scene(self._data, camera="frontview", scene_option=self._scene_option)
        obs = r.render()           # mujoco.Renderer already returns the image upright (row 0 = top)
        info = {"is_success": bool(self._env._check_success()), "object_state": self.object_states()}
        if self.segmentation:
            r.enable_segmentation_rendering()
            r.update_scene(self._data, camera="frontview", scene_option=self._scene_option)
            seg = r.render()       # [H, W, 2] (object id, object type), -1 for empty pixels
            r.disable_segmentation_rendering()
            geom = np.where(seg[..., 1] == mj.mjtObj.mjOBJ_GEOM, seg[..., 0], -1)
            info["segmentation"] = self._seg_lut[geom + 1]
        self._last = obs
        return obs, info

    def object_states(self) -> np.ndarray:
        """Ground-truth state per object, float32 [2, 14], the robot first, then the cube (the masks' id order):
        [is robot, is cube, position x, y, z (gripper's grip site | cube centre, in dm from the table's top centre),
        linear velocity (m/s), then the robot's two gripper finger joints (cm) | the cube's orientation quaternion
        (w, x, y, z), zeros after]. As ObjectReachingEnv.object_states, for train.py --slots state."""
        env, data = self._env, self._env.sim.data
        grip = env.robots[0].gripper["right"].important_sites["grip_site"]
        out = np.zeros((2, 14), np.float32)
        out[:, :2] = np.eye(2)
        out[0, 2:5] = 10.0 * (data.get_site_xpos(grip) - env.table_offset)
        out[0, 5:8] = data.get_site_xvelp(grip)
        out[0, 8:10] = 100.0 * data.qpos[env.robots[0]._ref_gripper_joint_pos_indexes["right"]]
        out[1, 2:5] = 10.0 * (data.get_body_xpos(env.cube.root_body) - env.table_offset)
        out[1, 5:8] = data.get_body_xvelp(env.cube.root_body)
        out[1, 8:12] = data.get_body_xquat(env.cube.root_body)
        return out

    def render(self):
        return self._last

    def close(self):
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None
            self._env.close()


# ============================== Shapes2D Navigation5x5 (numpy) ==============================
# Our implementation of the rules of ROCA's Navigation5x5 [ugadiarov-la-phystech-edu/shapes2d]: 5 shapes on
# a 5x5 grid; the last one is the goal and never moves; action = 4 * object + direction; pushing an
# object into the goal scores +1 and removes it; bumping a wall or another object costs -0.1; every
# step costs -0.01; the episode ends when no movable object is left (or after 100 steps).
GRID, NUM_SHAPES = 5, 5
STEP_REWARD, BUMP_REWARD, GOAL_REWARD = -0.01, -0.1, 1.0
DIRECTIONS = np.array([(1, 0), (0, -1), (-1, 0), (0, 1)])  # down, left, up, right as (row, col) moves
SHAPE_COLORS = np.array([(228, 26, 28), (55, 126, 184), (77, 175, 74), (152, 78, 163), (255, 127, 0)],
                        dtype=np.uint8)  # matplotlib Set1, as the reference
SHAPE_NAMES = ("circle", "triangle", "square", "parallelogram", "cross")  # object i is SHAPE_NAMES[i]; cross = goal


def _shape_mask(name: str, v: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Inside-test of a shape at cell coordinates v (down), u (right) in [0, 1], with a small margin."""
    m = 0.08
    v, u = (v - m) / (1 - 2 * m), (u - m) / (1 - 2 * m)    # shrink the shape into the cell
    inside = (v >= 0) & (v <= 1) & (u >= 0) & (u <= 1)
    if name == "circle":
        return (v - 0.5) ** 2 + (u - 0.5) ** 2 <= 0.25
    if name == "triangle":
        return inside & (np.abs(u - 0.5) <= v / 2)
    if name == "square":
        return inside
    if name == "parallelogram":
        return inside & (u - v / 2 >= 0) & (u - v / 2 <= 0.5)
    if name == "cross":
        return inside & ((np.abs(u - 0.5) <= 1 / 6) | (np.abs(v - 0.5) <= 1 / 6))
    raise ValueError(f"unknown shape {name!r}")


class Shapes2DEnv(gym.Env):
    """Push the 4 movable shapes into the goal shape (cross). Pure numpy, renders at any size."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, size: int = 64, max_steps: int = 100, render_mode: str | None = None):
        if size < 1 or max_steps < 1:
            raise ValueError(f"size={size}, max_steps={max_steps}: each must be >= 1")
        self.size, self.max_steps, self.render_mode = size, max_steps, render_mode
        self.observation_space = spaces.Box(0, 255, (size, size, 3), np.uint8)
        self.action_space = spaces.Discrete(4 * (NUM_SHAPES - 1))
        # Each pixel's cell and position inside the cell, fixed for the image size.
        coord = (np.arange(size) + 0.5) * GRID / size                  # [H] pixel centres in cell units
        self._cell = np.minimum(coord.astype(int), GRID - 1)          # [H]
        frac = coord - self._cell
        self._inside = np.stack([_shape_mask(n, frac[:, None], frac[None, :]) for n in SHAPE_NAMES])  # [5, H, W]
        self._pos = np.zeros((NUM_SHAPES, 2), dtype=int)               # (row, col); -1 once removed
        self._t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        cells = self.np_random.choice(GRID * GRID, NUM_SHAPES, replace=False)
        self._pos = np.stack([cells // GRID, cells % GRID], 1)
        self._t = 0
        return self._observe()

    def step(self, action):
        a = np.asarray(action)
        if a.shape != () or not np.issubdtype(a.dtype, np.integer) or not 0 <= int(a) < self.action_space.n:
            raise ValueError(f"action {action!r} is not an integer in [0, {self.action_space.n}): use "
                             f"4 * object + direction (object 0..3, direction 0 down, 1 left, 2 up, 3 right)")
        reward = self._move(*divmod(int(a), 4))
        self._t += 1
        obs, info = self._observe()
        terminated = info["is_success"]
        return obs, reward, terminated, (not terminated) and self._t >= self.max_steps, info

    def _move(self, obj: int, direction: int) -> float:
        """Apply the game rules to one move of object `obj`; returns the reward."""
        reward = STEP_REWARD
        if self._pos[obj, 0] < 0:                                      # removed objects do nothing
            return reward
        new = self._pos[obj] + DIRECTIONS[direction]
        hit = [i for i in range(NUM_SHAPES) if i != obj and (self._pos[i] == new).all()]
        if not ((0 <= new) & (new < GRID)).all():
            reward += BUMP_REWARD                                       # wall
        elif hit and hit[0] == NUM_SHAPES - 1:
            reward += GOAL_REWARD                                       # into the goal: scored and removed
            self._pos[obj] = -1
        elif hit:
            reward += BUMP_REWARD                                       # another object
        else:
            self._pos[obj] = new
        return reward

    def _observe(self):
        grid = np.zeros((GRID, GRID), dtype=int)                        # object id + 1 per cell, 0 empty
        for i, (r, c) in enumerate(self._pos):
            if r >= 0:
                grid[r, c] = i + 1
        ids = grid[self._cell[:, None], self._cell[None, :]]            # [H, W] object in each pixel's cell
        shape = np.maximum(ids - 1, 0)
        rows, cols = np.indices(ids.shape)
        seg = np.where((ids > 0) & self._inside[shape, rows, cols], ids, 0).astype(np.uint8)  # [H, W]
        obs = np.zeros((self.size, self.size, 3), dtype=np.uint8)
        obs[seg > 0] = SHAPE_COLORS[seg[seg > 0] - 1]
        self._last = obs
        return obs, {"segmentation": seg, "is_success": bool((self._pos[:-1, 0] < 0).all())}

    def render(self):
        return self._last


# ============================== Registry, collector, CLI ==============================
ENVS = {"ObjectReaching": "ObjectReachingEnv", "BlockLifting": "BlockLiftingEnv", "Shapes2D": "Shapes2DEnv"}
for _name, _cls in ENVS.items():
    if f"minizero/{_name}-v0" not in gym.registry:
        gym.register(id=f"minizero/{_name}-v0", entry_point=f"minizero.envs:{_cls}")


def make_env(name: str, **kw) -> gym.Env:
    """The one env factory: make_env("ObjectReaching", size=64) == gymnasium.make("minizero/ObjectReaching-v0")."""
    if name not in ENVS:
        raise ValueError(f"unknown environment {name!r}; valid names: {', '.join(ENVS)}")
    return gym.make(f"minizero/{name}-v0", **kw)


def collect_frames(name: str, num_frames: int, seed: int = 0, size: int = 64, progress: bool = True,
                   randomize_colors: str = "none", randomize_scene: bool = False, **env_kw) -> dict:
    """Roll a uniform random policy; frames uint8 [N, H, W, 3], masks uint8 [N, H, W], episode int32 [N]
    (frames of one episode are consecutive, from its reset observation to its last one) and, where the env gives
    info["object_state"] (ObjectReaching, BlockLifting), state float32 [N, objects, features]. randomize_colors:
    ObjectReachingEnv's, randomize_scene: BlockLiftingEnv's (with its 10-frame episodes), for slot-pretraining data."""
    from tqdm import tqdm
    if randomize_colors != "none":
        if name != "ObjectReaching":
            raise ValueError(f"randomize colors is implemented for ObjectReaching only, not {name!r}; drop the flag")
        env_kw["randomize_colors"] = randomize_colors
    if randomize_scene:
        if name != "BlockLifting":
            raise ValueError(f"randomize scene is implemented for BlockLifting only, not {name!r}; drop the flag")
        env_kw.update(randomize_scene=True, horizon=LIFT_SCENE_HORIZON)
    env = make_env(name, size=size, **env_kw)
    env.action_space.seed(seed)
    out = {"frames": np.zeros((num_frames, size, size, 3), np.uint8),
           "masks": np.zeros((num_frames, size, size), np.uint8), "episode": np.zeros(num_frames, np.int32)}
    obs, info = env.reset(seed=seed)
    if "object_state" in info:
        out["state"] = np.zeros((num_frames, *info["object_state"].shape), np.float32)
    episode, done = 0, False
    for i in tqdm(range(num_frames), desc=f"collect {name}", disable=not progress):
        out["frames"][i], out["masks"][i], out["episode"][i] = obs, info["segmentation"], episode
        if "state" in out:
            out["state"][i] = info["object_state"]
        if done:
            (obs, info), episode, done = env.reset(), episode + 1, False
        else:
            obs, _, terminated, truncated, info = env.step(env.action_space.sample())
            done = terminated or truncated
    env.close()
    return out


def mask_palette(masks: np.ndarray) -> np.ndarray:
    """Colour image [.., 3] of integer masks: 0 black, ids 1.. in distinct colours."""
    palette = np.array([(0, 0, 0), (255, 255, 255), (0, 114, 255), (0, 200, 80), (255, 220, 0), (230, 20, 20),
                        (200, 0, 255), (0, 220, 220), (255, 128, 0)], dtype=np.uint8)
    return palette[np.asarray(masks) % len(palette)]


def _cli(argv=None):
    parser = argparse.ArgumentParser(description="minizero environments: collect random-policy frames or show one")
    sub = parser.add_subparsers(dest="command", required=True)
    collect = sub.add_parser("collect", help="random-policy frames + masks + episode ids into an npz")
    show = sub.add_parser("show", help="PNG of one observation beside its segmentation mask")
    for p in (collect, show):
        p.add_argument("--env", required=True, choices=list(ENVS))
        p.add_argument("--out", required=True)
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--size", type=int, default=64)
    collect.add_argument("--frames", type=int, required=True)
    collect.add_argument("--randomize-colors", choices=RANDOMIZE_COLORS, default="none",
                         help="ObjectReaching only: domain-randomised colours (slot-pretraining data, not for agents)")
    collect.add_argument("--randomize-scene", action="store_true",
                         help="BlockLifting only: varied cube placement and arm pose (slot-pretraining data)")
    show.add_argument("--steps", type=int, default=5, help="random steps before the snapshot")
    args = parser.parse_args(argv)
    if args.command == "collect":
        try:
            data = collect_frames(args.env, args.frames, seed=args.seed, size=args.size,
                                  randomize_colors=args.randomize_colors, randomize_scene=args.randomize_scene)
        except ValueError as e:          # --randomize-colors / --randomize-scene for an env that has none
            parser.error(str(e))
        from minizero.common import atomic_savez
        atomic_savez(args.out, data)
        print(f"wrote {args.out}: {args.frames} frames, {int(data['episode'][-1]) + 1} episodes")
    else:
        from PIL import Image
        env = make_env(args.env, size=args.size)
        env.action_space.seed(args.seed)
        obs, info = env.reset(seed=args.seed)
        for _ in range(args.steps):
            obs, _, terminated, truncated, info = env.step(env.action_space.sample())
            if terminated or truncated:
                obs, info = env.reset()
        pair = np.concatenate([obs, mask_palette(info["segmentation"])], axis=1)    # [H, 2W, 3]
        scale = max(1, 256 // args.size)
        Image.fromarray(pair).resize((pair.shape[1] * scale, pair.shape[0] * scale), Image.NEAREST).save(args.out)
        print(f"wrote {args.out}: object ids {sorted(set(np.unique(info['segmentation'])) - {0})}")
        env.close()


if __name__ == "__main__":
    _cli()
