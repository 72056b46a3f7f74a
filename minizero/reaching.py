"""Object Reaching's scene (paper §5): CausalWorld's TriFinger reaching task, rebuilt in pybullet from its values.

The moving finger (finger 120, green) must touch the blue cube among 3 distractor cubes [OCRL envs/cw_envs/target.py,
OZ-fork]: Box(3) joint-position targets, frame skip 10, reward 1 and end on the target, end with 0 on a distractor,
125 steps. The fingertip p touches a cube with centre c when mean_i |p_i - c_i| < 0.021 m (CausalWorld's reaching
test, as in OCRL's SingleFingerReachTask); the cubes are non-colliding (visual-only) bodies, as CausalWorld's
silhouette objects. The scene is tested against a recording of CausalWorld itself (data/reference/).

The robot (URDF, joint limits, control law, kinematics) is minizero/finger.py; the registry, `make_env` and the frame
collector are minizero/envs.py, which re-exports the names below (envs.ObjectReachingEnv, ...).
"""
import colorsys
import contextlib
import math
import os
import sys
import tempfile

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from minizero.finger import (ASSETS, FINGER_RGB, FINGERS, FLOOR_HEIGHT, JOINTS_HELD, JOINTS_RAISED, LINK_DYNAMICS,
                             MOVING_FINGER, action_to_joints, light_meshes_dir, pd_torque, trifinger_urdf)


def check_box_action(action, dim: int) -> np.ndarray:
    """Validate a continuous action where it enters step(); out-of-range values are clipped to [-1, 1]."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape != (dim,):
        raise ValueError(f"action has shape {a.shape}, expected ({dim},): pass one value in [-1, 1] per "
                         f"action dimension (env.action_space = Box(-1, 1, ({dim},)))")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action {a} contains NaN or inf; the policy produced invalid numbers")
    return np.clip(a, -1.0, 1.0)


@contextlib.contextmanager
def _quiet_c_stdout():
    """pybullet's C code prints 'argv[0]=' on every connect; keep it out of logs and notebook outputs."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


# CausalWorld's values (causal_world 1.2 with OCRL's target task).
SIM_DT = 1.0 / 250               # CausalWorld physics step; frame skip 10 -> 25 Hz control
CUBE_SIZE = 0.055                # cube side [OCRL]
CUBE_Z = FLOOR_HEIGHT + 0.0325   # cube centre height: OCRL's height limit 0.0325 above CausalWorld's floor
REACH_THRESHOLD = 0.021          # mean abs distance tip - cube centre [CausalWorld reaching task]
CUBE_GAP = 0.065                 # cube centres differ by >= this in x or y [OCRL _get_random_positions]
CUBE_MAX_RADIUS = 0.15           # CausalWorld stage.random_position radius, area-uniform
CUBE_ANGLES = (-3.14, 3.14 / 4)  # angle limits OCRL passes to random_position ("hard" mode)
COLORS = {"blue": (0.0, 0.0, 1.0), "green": (0.0, 0.5, 0.0), "yellow": (1.0, 1.0, 0.0), "red": (1.0, 0.0, 0.0)}
TARGET_COLOR = "blue"            # OCRL cw-target-N4C4S1S1-hard: target blue, distractors from the rest
# The stage: two meshes at z = 0.01, the table and the round arena wall (a concave trimesh the fingers collide with),
# above pybullet's transparent plane [CausalWorld _create_stage].
TABLE_RGB, WALL_RGB = (0.31, 0.27, 0.25), (0.95, 0.95, 0.95)
# CausalWorld's viewing camera (render()): 320x240 TinyRenderer image; OCRL resizes it to 64x64, bilinear.
CAMERA = dict(cameraTargetPosition=(0, 0, 0), distance=0.6, yaw=0, pitch=-60, roll=0, upAxisIndex=2)
CAMERA_FOV, CAMERA_NEAR, CAMERA_FAR, CAMERA_WH = 60.0, 0.1, 100.0, (320, 240)
# We render the same view at half that size, then resize as OCRL does: 1.8 grey levels (of 255) off OCRL's frame,
# mean abs, at a quarter of the pixels (benchmarks/RESULTS.md; ObjectReachingEnv.ocrl_frame is the exact one).
RENDER_WH = (160, 120)
# Segmentation ids: 0 stage and empty pixels, 1 the moving finger (with its base), 2..5 the cubes, 6 and 7 the
# fixed fingers 0 (red) and 240 (blue).
SEG_FINGER, SEG_FIRST_CUBE, SEG_FIXED = 1, 2, {0: 6, 240: 7}
# ObjectReachingEnv(randomize_colors=...): slot-pretraining data only
RANDOMIZE_COLORS = ("none", "cubes", "cubes+finger", "all")


def sample_cube_positions(rng: np.random.Generator, num: int = 4) -> np.ndarray:
    """Random non-overlapping cube centres [num, 3] on the table, in CausalWorld's sampling region."""
    out = []
    while len(out) < num:
        angle, radius = rng.uniform(*CUBE_ANGLES), math.sqrt(rng.uniform(0.0, CUBE_MAX_RADIUS ** 2))
        p = np.array([radius * math.cos(angle), radius * math.sin(angle), CUBE_Z])
        if all(np.abs(p[:2] - o[:2]).max() >= CUBE_GAP for o in out):
            out.append(p)
    return np.stack(out)


class _Scene:
    """One pybullet world of Object Reaching: the stage (optional), the TriFinger and the cubes (optional).
    parts[(body, link)] = segmentation id of every visual part, for the masks."""

    def __init__(self, stage: bool, cubes: int, visual_dir: str):
        import pybullet
        import pybullet_data
        from pybullet_utils import bullet_client
        with _quiet_c_stdout():
            p = self.p = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        p.setPhysicsEngineParameter(deterministicOverlappingPairs=1)
        p.setGravity(0, 0, -9.81)
        p.setTimeStep(SIM_DT)
        self.parts, self.stage, self.hidden = {}, [], set()
        if stage:
            p.setAdditionalSearchPath(pybullet_data.getDataPath())
            self.stage.append(p.loadURDF("plane_transparent.urdf", [0, 0, 0]))
            for mesh, rgb, flags in (("trifinger_table_without_border", TABLE_RGB, 0),
                                     ("frame_wall", WALL_RGB, pybullet.GEOM_FORCE_CONCAVE_TRIMESH)):
                shape = p.createCollisionShape(pybullet.GEOM_MESH, fileName=f"{ASSETS}/{mesh}.stl", flags=flags)
                body = p.createMultiBody(0, shape, -1, basePosition=[0, 0, 0.01])   # drawn from its collision mesh
                p.changeVisualShape(body, -1, rgbaColor=[*rgb, 1.0])
                self.stage.append(body)
        with tempfile.NamedTemporaryFile("w", suffix=".urdf") as f:  # pybullet loads URDFs from files only
            f.write(trifinger_urdf(visual_dir))
            f.flush()
            self.robot = p.loadURDF(f.name, [0, 0, 0], [0, 0, 0, 1], useFixedBase=True,
                                    flags=pybullet.URDF_USE_INERTIA_FROM_FILE | pybullet.URDF_USE_SELF_COLLISION)
        self.link = {p.getJointInfo(self.robot, j)[12].decode(): j for j in range(p.getNumJoints(self.robot))}
        self.joints = [self.link[f"{part}_{f}"] for f in FINGERS for part in ("upper", "middle", "lower")]  # [9]
        for j in self.joints:
            p.changeDynamics(self.robot, j, **LINK_DYNAMICS)
        # Torque control through CausalWorld's PD law (finger.pd_torque): switch off pybullet's velocity motors.
        p.setJointMotorControlArray(self.robot, self.joints, pybullet.VELOCITY_CONTROL, targetVelocities=[0] * 9,
                                    forces=[0] * 9)
        for f in FINGERS:
            for part in ("base", "upper", "middle", "lower"):
                self.parts[(self.robot, self.link[f"{part}_{f}"])] = SEG_FINGER if f == MOVING_FINGER else SEG_FIXED[f]
        half = [CUBE_SIZE / 2] * 3
        self.cubes = [p.createMultiBody(0, -1, p.createVisualShape(pybullet.GEOM_BOX, halfExtents=half),
                                        basePosition=[0, 0, -1]) for _ in range(cubes)]
        for i, c in enumerate(self.cubes):
            self.parts[(c, -1)] = SEG_FIRST_CUBE + i
        # look-up table from pybullet's object-and-link mask code (body * 64 + link + 1) to our segmentation ids
        self.lut = np.zeros(64 * (max(b for b, _ in self.parts) + 2), np.uint8)
        for (body, link), sid in self.parts.items():
            self.lut[body * 64 + link + 1] = sid
        self.view = p.computeViewMatrixFromYawPitchRoll(**CAMERA)
        self.proj = p.computeProjectionMatrixFOV(CAMERA_FOV, CAMERA_WH[0] / CAMERA_WH[1], CAMERA_NEAR, CAMERA_FAR)

    def hide(self, which):
        """Make the robot's parts (finger, part name) for which which(finger, part) holds invisible for good
        (TinyRenderer skips alpha-0 shapes)."""
        for f in FINGERS:
            for part in ("base", "upper", "middle", "lower"):
                if which(f, part):
                    self.hidden.add(self.link[f"{part}_{f}"])
                    self.p.changeVisualShape(self.robot, self.link[f"{part}_{f}"], rgbaColor=[0, 0, 0, 0])

    def colour(self, body, link, rgb):
        if body != self.robot or link not in self.hidden:
            self.p.changeVisualShape(body, link, rgbaColor=[*rgb, 1.0])

    def set_joints(self, q, qd=None):
        for i, j in enumerate(self.joints):
            self.p.resetJointState(self.robot, j, q[i], 0.0 if qd is None else qd[i])

    def joint_states(self) -> tuple[np.ndarray, np.ndarray]:
        """Angles and velocities [9] of all joints, fingers 0, 120, 240."""
        states = self.p.getJointStates(self.robot, self.joints)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def render(self, wh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """TinyRenderer image of the camera at wh = (width, height): RGB [H, W, 3], depth [H, W], segmentation ids
        [H, W]."""
        import pybullet
        w, h = wh
        _, _, rgba, depth, seg = self.p.getCameraImage(
            w, h, self.view, self.proj, renderer=pybullet.ER_TINY_RENDERER,
            flags=pybullet.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX)
        seg = np.asarray(seg, np.int64).reshape(h, w)
        code = np.where(seg >= 0, (seg & 0xFFFFFF) * 64 + (seg >> 24), 0)   # (link + 1) sits in the top bits
        return (np.asarray(rgba, np.uint8).reshape(h, w, 4)[..., :3], np.asarray(depth, np.float32).reshape(h, w),
                self.lut[code])


def _over(front, back):
    """Layer `front` drawn over `back` (each RGB, depth, segmentation ids) by a per-pixel depth test."""
    near = front[1] < back[1]                                                # [H, W]
    return (np.where(near[..., None], front[0], back[0]), np.where(near, front[1], back[1]),
            np.where(near, front[2], back[2]))


def camera_pixels(points: np.ndarray, size: int) -> np.ndarray:
    """Where world points [N, 3] (m) land in ObjectReaching's size x size frame: pixel (column, row) [N, 2], from the
    camera's view and projection matrices (OpenGL, column-major) and the frame's aspect-dropping resize."""
    import pybullet
    view = np.array(pybullet.computeViewMatrixFromYawPitchRoll(**CAMERA)).reshape(4, 4).T
    proj = np.array(pybullet.computeProjectionMatrixFOV(CAMERA_FOV, CAMERA_WH[0] / CAMERA_WH[1], CAMERA_NEAR,
                                                        CAMERA_FAR)).reshape(4, 4).T
    clip = np.c_[np.asarray(points, np.float64), np.ones(len(points))] @ (proj @ view).T      # [N, 4]
    ndc = clip[:, :2] / clip[:, 3:]
    return np.stack([(ndc[:, 0] + 1) / 2 * size, (1 - ndc[:, 1]) / 2 * size], axis=1)


def _resize(img: np.ndarray, size: int, nearest: bool = False) -> np.ndarray:
    """OCRL's frame: PIL's bilinear resize to size x size (aspect not kept); nearest for masks."""
    from PIL import Image
    return np.asarray(Image.fromarray(img).resize((size, size), Image.NEAREST if nearest else Image.BILINEAR))


class ObjectReachingEnv(gym.Env):
    """CausalWorld's TriFinger: finger 120 (green) touches the blue cube among three others; image observation only.

    Physics runs in one pybullet world that is CausalWorld's scene. Frames are joined from three more worlds that
    only draw, each its layer: the stage (drawn once), the fixed fingers with every finger's base (drawn once per
    pose they stop in, lighter meshes) and the moving finger's links with the cubes (every step, lighter meshes). A
    per-pixel depth test joins the layers as one render would draw them; ocrl_frame renders the full scene."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}
    num_cubes = 4

    def __init__(self, size: int = 64, max_steps: int = 125, frame_skip: int = 10, segmentation: bool = True,
                 render_mode: str | None = None, randomize_colors: str = "none"):
        """randomize_colors: 'none', or domain randomisation for slot-pretraining frames only (_randomize_colors):
        'cubes', 'cubes+finger' or 'all' (cubes, the moving finger and the table). The target cube's colour is then
        random too, so an agent could not tell it apart: never train an agent on it."""
        if randomize_colors not in RANDOMIZE_COLORS:
            raise ValueError(f"randomize_colors={randomize_colors!r}; valid: {', '.join(RANDOMIZE_COLORS)}")
        if size < 1 or max_steps < 1 or frame_skip < 1:
            raise ValueError(f"size={size}, max_steps={max_steps}, frame_skip={frame_skip}: each must be >= 1")
        self.size, self.max_steps, self.frame_skip = size, max_steps, frame_skip
        self.randomize_colors = randomize_colors
        self.segmentation, self.render_mode = segmentation, render_mode
        self.observation_space = spaces.Box(0, 255, (size, size, 3), np.uint8)
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        import pybullet
        self._pb = pybullet
        self._sim = _Scene(stage=True, cubes=self.num_cubes, visual_dir=ASSETS)
        # The three layers a frame is made of, each a world that draws only its part (the rest hidden):
        self._stage = _Scene(stage=True, cubes=0, visual_dir=ASSETS)                        # table, wall, plane
        self._fixed = _Scene(stage=False, cubes=0, visual_dir=light_meshes_dir())          # fixed fingers, bases
        self._fg = _Scene(stage=False, cubes=self.num_cubes, visual_dir=light_meshes_dir())  # moving links, cubes
        moving_link = lambda f, part: f == MOVING_FINGER and part != "base"    # noqa: E731
        self._stage.hide(lambda f, part: True)
        self._fixed.hide(moving_link)
        self._fg.hide(lambda f, part: not moving_link(f, part))
        self._render_wh = RENDER_WH if size <= RENDER_WH[1] else CAMERA_WH
        self._look = (FINGER_RGB[MOVING_FINGER], TABLE_RGB)   # the moving finger's and the table's colours
        self._backgrounds = {}                   # background layers by (look, fixed fingers' pose)
        self._moving = slice(3, 6)               # finger 120's joints among the 9
        self._cube_pos, self._cube_rgb = np.zeros((self.num_cubes, 3)), np.zeros((self.num_cubes, 3))
        self._target, self._t, self._last = 0, 0, None
        self._q_target = np.tile(JOINTS_HELD, 3)

    # ---------------- episode ----------------
    def reset(self, *, seed=None, options=None):
        """A new episode: all fingers raised, four new cubes. options may fix the layout, as a recorded episode
        had it: {"cube_positions": [4, 3] centres, "cube_colors": [4, 3] RGB, "target": index of the blue cube}."""
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"cube_positions", "cube_colors", "target"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; valid: cube_positions, cube_colors, target")
        self._sim.set_joints(np.tile(JOINTS_RAISED, 3))
        self._q_target = np.tile(JOINTS_HELD, 3)
        self._cube_pos = sample_cube_positions(self.np_random, self.num_cubes)
        self._target = int(self.np_random.integers(self.num_cubes))
        others = [c for c in COLORS if c != TARGET_COLOR]
        for i in range(self.num_cubes):
            color = TARGET_COLOR if i == self._target else others[self.np_random.integers(len(others))]
            self._cube_rgb[i] = COLORS[color]
        if "cube_positions" in options:
            self._cube_pos = np.array(options["cube_positions"], dtype=np.float64).reshape(self.num_cubes, 3)
        if "cube_colors" in options:
            self._cube_rgb = np.array(options["cube_colors"], dtype=np.float64).reshape(self.num_cubes, 3)
        self._target = int(options.get("target", self._target))
        for i, pos in enumerate(self._cube_pos):
            for scene in (self._sim, self._fg):
                scene.p.resetBasePositionAndOrientation(scene.cubes[i], pos.tolist(), [0, 0, 0, 1])
        if self.randomize_colors != "none":
            self._randomize_colors(finger=self.randomize_colors != "cubes", table=self.randomize_colors == "all")
        for scene in (self._sim, self._fg):
            for cube, rgb in zip(scene.cubes, self._cube_rgb):
                scene.colour(cube, -1, rgb)
        self._t = 0
        return self._observe(False)

    def _randomize_colors(self, finger: bool, table: bool):
        """Slot-pretraining data: the target cube and the finger are in every frame, one of each, so a slot model
        can keep them in the background's slot. Here the cubes (and the moving finger, and the table, as asked) keep
        their colours with probability 1/2, else get random ones: the finger and table uniform RGB, each cube one of
        the 4 task colours (blue as likely as the rest) or a random saturated hue. The task's own look stays one
        point of this distribution."""
        rng = self.np_random
        if finger:
            rgb = FINGER_RGB[MOVING_FINGER] if rng.random() < 0.5 else tuple(rng.uniform(0.0, 1.0, 3))
            self._recolour_finger(rgb)
        if table:
            self._recolour_table(TABLE_RGB if rng.random() < 0.5 else tuple(rng.uniform(0.1, 0.9, 3)))
        if rng.random() < 0.5:
            return
        for i in range(self.num_cubes):
            if rng.random() < 0.5:
                self._cube_rgb[i] = COLORS[list(COLORS)[rng.integers(len(COLORS))]]
            else:
                self._cube_rgb[i] = colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.6, 1.0), rng.uniform(0.5, 1.0))

    def _recolour_finger(self, rgb):
        rgb = tuple(float(c) for c in rgb)
        if rgb != self._look[0]:
            for scene in (self._sim, self._fixed, self._fg):
                for part in ("base", "upper", "middle", "lower"):
                    scene.colour(scene.robot, scene.link[f"{part}_{MOVING_FINGER}"], rgb)
            self._look = (rgb, self._look[1])

    def _recolour_table(self, rgb):
        rgb = tuple(float(c) for c in rgb)
        if rgb != self._look[1]:
            for scene in (self._sim, self._stage):
                scene.colour(scene.stage[1], -1, rgb)
            self._look = (self._look[0], rgb)

    def _simulate(self, action) -> tuple[float, bool, bool]:
        """Advance physics by one env step (frame_skip physics steps of CausalWorld's PD law on all 9 joints, the fixed
        fingers held at JOINTS_HELD); returns reward, touched target, touched any cube. Everything step() does but
        drawing."""
        self._q_target[self._moving] = action_to_joints(check_box_action(action, 3))
        p = self._sim.p
        for _ in range(self.frame_skip):
            q, qd = self._sim.joint_states()
            p.setJointMotorControlArray(self._sim.robot, self._sim.joints, self._pb.TORQUE_CONTROL,
                                        forces=pd_torque(self._q_target, q, qd).tolist())
            p.stepSimulation()
        self._t += 1
        touched = np.abs(self._cube_pos - self.tip_position()).mean(axis=1) < REACH_THRESHOLD  # [4]
        return float(touched[self._target]), bool(touched[self._target]), bool(touched.any())

    def step(self, action):
        reward, success, touched_any = self._simulate(action)
        obs, info = self._observe(success)
        return obs, reward, touched_any, (not touched_any) and self._t >= self.max_steps, info

    def peek(self, action, observe: bool = False):
        """What step(action) would bring, without taking it: (reward, touched target, touched any cube), plus the
        (obs, info) it would show when observe=True. The physics state is saved and restored, so the episode goes
        on as if nothing happened. For planners and probes that ask the true simulator."""
        p, t, last, q_target = self._sim.p, self._t, self._last, self._q_target.copy()
        saved = p.saveState()
        try:
            out = self._simulate(action)
            if observe:
                out = out + self._observe(out[1])
        finally:
            p.restoreState(saved)
            p.removeState(saved)
            self._t, self._last, self._q_target = t, last, q_target
        return out

    # ---------------- state ----------------
    def tip_position(self) -> np.ndarray:
        """Fingertip world position [3] of the moving finger, from the simulator."""
        tip = self._sim.link[f"tip_{MOVING_FINGER}"]
        return np.array(self._sim.p.getLinkState(self._sim.robot, tip, computeForwardKinematics=True)[4])

    def joint_positions(self) -> np.ndarray:
        """The moving finger's joint angles [3]."""
        return self._sim.joint_states()[0][self._moving]

    def set_joint_positions(self, q, qd=None):
        """Put the moving finger at joint angles q [3] (velocities qd, default 0), the fixed fingers unchanged."""
        q_all, qd_all = self._sim.joint_states()
        q_all[self._moving] = q
        qd_all[self._moving] = 0.0 if qd is None else qd
        self._sim.set_joints(q_all, qd_all)

    def object_states(self) -> np.ndarray:
        """Ground-truth state per object, float32 [5, 14], the finger first, then the cubes in mask-id order:
        [is finger, is cube, position x, y, z (fingertip | cube centre, in dm), colour RGB, joint angles (rad),
        joint velocities (rad/s / 10, so they stay within about +-3)]. Like OCRL's object-wise "gt" state;
        train.py --slots state reads it."""
        out = np.zeros((1 + self.num_cubes, 14), np.float32)
        q, qd = self._sim.joint_states()
        out[0, 0], out[0, 2:5] = 1.0, 10.0 * self.tip_position()
        out[0, 8:11], out[0, 11:14] = q[self._moving], qd[self._moving] / 10.0
        out[1:, 1], out[1:, 2:5], out[1:, 5:8] = 1.0, 10.0 * self._cube_pos, self._cube_rgb
        return out

    # ---------------- frames ----------------
    def _layer(self, scene, q=None):
        """One layer's image at joint angles q [9]: RGB [H, W, 3], depth [H, W], segmentation ids [H, W]."""
        if q is not None:
            scene.set_joints(q)
        return scene.render(self._render_wh)

    def _background(self, q):
        """Stage and fixed fingers at the joint angles q [9], drawn once per look and pose of the fixed fingers
        (they settle in ~7 steps of an episode and stay unless the moving finger pushes them)."""
        key, stage = (self._look, *np.round(np.r_[q[:3], q[6:]], 3)), (self._look, "stage")
        if key not in self._backgrounds:
            if len(self._backgrounds) > 256:
                self._backgrounds.clear()
            if stage not in self._backgrounds:
                self._backgrounds[stage] = self._layer(self._stage)
            self._backgrounds[key] = _over(self._layer(self._fixed, q), self._backgrounds[stage])
        return self._backgrounds[key]

    def _observe(self, success: bool):
        q, _ = self._sim.joint_states()
        rgb, _, seg = _over(self._layer(self._fg, q), self._background(q))
        obs = _resize(rgb, self.size)
        info = {"is_success": success, "target_id": SEG_FIRST_CUBE + self._target,
                "object_state": self.object_states(),
                "fingertip_pixel": camera_pixels(self.tip_position()[None], self.size)[0].astype(np.float32)}
        if self.segmentation:
            info["segmentation"] = _resize(seg, self.size, nearest=True)
        self._last = obs
        return obs, info

    def ocrl_frame(self) -> np.ndarray:
        """The frame exactly as OCRL makes it: the whole simulator scene at 320x240, resized to size x size."""
        return _resize(self._sim.render(CAMERA_WH)[0], self.size)

    def render(self):
        return self._last

    def close(self):
        for name in ("_sim", "_stage", "_fixed", "_fg"):
            scene = getattr(self, name, None)
            if scene is not None:
                scene.p.disconnect()
                setattr(self, name, None)
