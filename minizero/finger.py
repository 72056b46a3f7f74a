"""The TriFinger Edu robot of Object Reaching (paper §5; reaching.py builds the env around it): CausalWorld's joint
limits and control law, forward and inverse kinematics of the moving finger, and the URDF pybullet loads.

The robot is CausalWorld's TriFinger Edu: three fingers at 0, 120 and 240 degrees around the arena, one body.
Finger 120 (green) moves; fingers 0 (red) and 240 (blue) are held raised. An action a in [-1, 1]^3 asks for joint
targets q* = JOINT_LOW + (a + 1) / 2 (JOINT_HIGH - JOINT_LOW) of the moving finger, and every physics step
(1/250 s, 10 per env step) each joint gets the torque

    tau = clip(clip(KP (q* - q) - KV qdot, +-MAX_TORQUE) - KSAFE qdot, +-MAX_TORQUE)        (pd_torque)

In code: `fingertip_position(finger_ik(p))` is p for a reachable point p. minizero.envs re-exports these names.
The meshes in minizero/assets/trifinger/ are the official TriFinger Edu meshes (robot_properties_fingers, BSD-3,
its LICENSE beside them); the URDF below is written from that package's trifingeredu.urdf as CausalWorld ships it.
"""
import atexit
import math
import os
import shutil
import struct
import tempfile

import numpy as np

ASSETS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "assets", "trifinger")

# CausalWorld TriFingerAction / TriFingerRobot (causal_world 1.2, envs/robot/).
JOINT_LOW = np.array([-1.57, -1.2, -3.0])   # joint-position bounds that actions in [-1, 1] map onto
JOINT_HIGH = np.array([1.0, 1.57, 3.0])     # (inside the URDF's +-pi/2, +-pi/2, +-pi)
JOINTS_RAISED = np.array([-1.56, -0.08, -2.7])  # every finger's reset pose (joint_positions_raised)
# OCRL sends the fixed fingers the action JOINTS_RAISED; CausalWorld clips it to [-1, 1] before mapping it:
JOINTS_HELD = JOINT_LOW + (np.clip(JOINTS_RAISED, -1, 1) + 1) / 2 * (JOINT_HIGH - JOINT_LOW)   # (-1.57, 0.074, -3.0)
KP = np.array([10.0, 10.0, 10.0])           # position gains
KV = np.array([0.1, 0.3, 0.001])            # velocity gains
KSAFE = np.array([0.08, 0.08, 0.04])        # the safety damping applied after the first torque clip
MAX_TORQUE = 0.36                           # N m, motor limit
# Finger links' contact and damping parameters (CausalWorld's changeDynamics on every moving link).
LINK_DYNAMICS = dict(maxJointVelocity=1e3, restitution=0.8, jointDamping=0.0, lateralFriction=0.1,
                     spinningFriction=0.1, rollingFriction=0.1, linearDamping=0.5, angularDamping=0.5,
                     contactStiffness=0.1, contactDamping=0.05)

# Placement [trifinger_edu.urdf]: the fingers' mounting frame 0.34 m above pybullet's world origin, turned -90
# degrees; finger f's base FINGER_RADIUS from the centre, turned -f degrees in it. The table's top is at z = 0.011.
MOUNT_HEIGHT, MOUNT_YAW, FINGER_RADIUS = 0.34, -math.pi / 2, 0.0455
FINGERS = (0, 120, 240)
MOVING_FINGER = 120
FINGER_RGB = {0: (0.6, 0.0, 0.0), 120: (0.0, 0.6, 0.0), 240: (0.0, 0.0, 0.6)}   # red, green (moves), blue
FLOOR_HEIGHT = 0.011


def action_to_joints(action) -> np.ndarray:
    """The joint-position targets [3] an action in [-1, 1] asks for (CausalWorld's joint_positions mode)."""
    return JOINT_LOW + (np.asarray(action) + 1.0) / 2.0 * (JOINT_HIGH - JOINT_LOW)


def joints_to_action(q) -> np.ndarray:
    """The action [3] in [-1, 1] whose joint-position targets are q (the inverse of action_to_joints)."""
    return 2.0 * (np.asarray(q) - JOINT_LOW) / (JOINT_HIGH - JOINT_LOW) - 1.0


def pd_torque(q_target, q, qd) -> np.ndarray:
    """CausalWorld's joint torques [3F] for targets q_target at angles q and velocities qd [3F], F fingers."""
    q_target, q, qd = (np.reshape(x, (-1, 3)) for x in (q_target, q, qd))      # [F, 3]
    tau = np.clip(KP * (q_target - q) - KV * qd, -MAX_TORQUE, MAX_TORQUE)
    return np.clip(tau - KSAFE * qd, -MAX_TORQUE, MAX_TORQUE).reshape(-1)


def _rot(axis: int, a: float) -> np.ndarray:
    """3x3 rotation by angle a about coordinate axis 0 (x), 1 (y) or 2 (z)."""
    c, s = math.cos(a), math.sin(a)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def finger_base(f: int) -> tuple[np.ndarray, float]:
    """World position [3] of finger f's first joint, and the finger's yaw (rad)."""
    yaw = MOUNT_YAW - math.radians(f)
    return np.array([0.0, 0.0, MOUNT_HEIGHT]) + _rot(2, yaw) @ np.array([-FINGER_RADIUS, 0.0, 0.0]), yaw


FINGER_BASE, FINGER_YAW = finger_base(MOVING_FINGER)   # (0.0394, -0.0228, 0.34), 150 degrees
_FINGER_ROT = _rot(2, FINGER_YAW)


def fingertip_position(q) -> np.ndarray:
    """World position [3] of the moving finger's tip at its joint angles q [3] (forward kinematics of the URDF)."""
    p = np.array([0.0, -0.03745, -0.16]) + _rot(1, q[2]) @ np.array([0.0, -0.008, -0.16])  # joint 3 -> tip
    p = np.array([0.0, -0.014, 0.0]) + _rot(1, q[1]) @ p                                   # joint 2
    return FINGER_BASE + _FINGER_ROT @ (_rot(0, -q[0]) @ p)      # joint 1 turns about -x


def finger_ik(target, q0=None, restarts: int = 6, iters: int = 60, seed: int = 0) -> np.ndarray:
    """Joint angles [3] inside JOINT_LOW..HIGH whose fingertip is nearest `target` (damped least squares),
    starting from q0 (keeps the elbow on q0's side) and then from random starts until one is exact."""
    rng, target = np.random.default_rng(seed), np.asarray(target, dtype=np.float64)
    starts = ([np.asarray(q0, dtype=np.float64)] if q0 is not None else []) + \
        [rng.uniform(JOINT_LOW, JOINT_HIGH) for _ in range(restarts)]
    best_q, best_err = None, np.inf
    for q in starts:
        for _ in range(iters):
            tip = fingertip_position(q)
            jac = np.stack([(fingertip_position(q + 1e-6 * e) - tip) / 1e-6 for e in np.eye(3)], 1)  # [3, 3]
            q = np.clip(q + jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(3), target - tip),
                        JOINT_LOW, JOINT_HIGH)
        err = np.abs(fingertip_position(q) - target).mean()
        if err < best_err:
            best_q, best_err = q, err
        if err < 1e-5:
            break
    return best_q


# ------------------------------ the URDF ------------------------------
def _inertial(mass, com="0 0 0", ixx=0.0, iyy=0.0, izz=0.0, ixy=0.0, iyz=0.0):
    return (f'<inertial><origin xyz="{com}"/><mass value="{mass}"/><inertia ixx="{ixx}" iyy="{iyy}" izz="{izz}" '
            f'ixy="{ixy}" ixz="0" iyz="{iyz}"/></inertial>')


def _mesh(name, origin, f, collide, visual_dir):
    geometry = '<origin xyz="{}"/><geometry><mesh filename="{}/{}.stl"/></geometry>'
    out = f'<visual>{geometry.format(origin, visual_dir, name)}<material name="finger_{f}"/></visual>'
    return out + (f'<collision>{geometry.format(origin, ASSETS, name)}</collision>' if collide else "")


def _fixed(parent, child, xyz, yaw=0.0):
    return (f'<joint name="{parent}_to_{child}" type="fixed"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz}" rpy="0 0 {yaw}"/></joint>')


def _finger(f: int, visual_dir: str) -> str:
    """Finger f: its fixed base (visual only, as in CausalWorld's copy), upper, middle, lower link, tip."""
    base_parts = [("base_back", "-0.17995 0 0"), ("base_front", "0.0255 0 0"),
                  ("base_side_left", "0.0255 0.02 0.08"), ("base_top", "0.0255 0 0.08")]
    links = [
        f'<link name="base_{f}">' + "".join(_mesh(n, o, f, False, visual_dir) for n, o in base_parts)
        + _inertial(1.0, "-0.1 0 0.4", 0.0608333, 0.0566667, 0.0108333) + '</link>',
        # inertias as in the URDF (its own comment: estimates, borrowed from the middle link and Solo's leg)
        f'<link name="upper_{f}">{_mesh("upper_link", "0.0195 0 0", f, True, visual_dir)}'
        + _inertial(0.14854, "-0.079 0 0", 0.00003, 0.00041, 0.00041, ixy=0.00005) + '</link>',
        f'<link name="middle_{f}">{_mesh("middle_link", "0 0 0", f, True, visual_dir)}'
        + _inertial(0.14854, "0 -0.019 -0.079", 0.00041, 0.00041, 0.00003, iyz=0.00005) + '</link>',
        f'<link name="lower_{f}">{_mesh("lower_link", "0 0 0", f, True, visual_dir)}'
        + _inertial(0.0307, "0 -0.009 -0.089", 0.00012, 0.00012, 0.0) + '</link>',
        f'<link name="tip_{f}">' + _inertial(0.01, "0 0 0", 1.6667e-7, 1.6667e-7, 1.6667e-7) + '</link>',
    ]
    joints = [(f"joint_1_{f}", f"base_{f}", f"upper_{f}", "0 0 0", "-1 0 0", math.pi / 2),
              (f"joint_2_{f}", f"upper_{f}", f"middle_{f}", "0 -0.014 0", "0 1 0", math.pi / 2),
              (f"joint_3_{f}", f"middle_{f}", f"lower_{f}", "0 -0.03745 -0.16", "0 1 0", math.pi)]
    links += [f'<joint name="{n}" type="revolute"><parent link="{p}"/><child link="{c}"/><origin xyz="{o}"/>'
              f'<axis xyz="{ax}"/><limit lower="{-lim}" upper="{lim}" effort="1000" velocity="1000"/></joint>'
              for n, p, c, o, ax, lim in joints]
    links.append(_fixed(f"lower_{f}", f"tip_{f}", "0 -0.008 -0.16"))
    xy = _rot(2, -math.radians(f)) @ np.array([-FINGER_RADIUS, 0.0, 0.0])
    links.append(_fixed("mount", f"base_{f}", f"{xy[0]:.10f} {xy[1]:.10f} 0", -math.radians(f)))
    return "\n".join(links)


def trifinger_urdf(visual_dir: str = ASSETS) -> str:
    """The TriFinger Edu as URDF text: links base_F, upper_F, middle_F, lower_F, tip_F for F in FINGERS, joints
    joint_1_F..joint_3_F; visual meshes from visual_dir (collisions always use the official meshes)."""
    # One element a line: pybullet reads a URDF line by line into a fixed buffer, and a line of ~10k characters breaks.
    return "\n".join(
        ['<robot name="trifingeredu">']
        + [f'<material name="finger_{f}"><color rgba="{r} {g} {b} 1"/></material>' for f, (r, g, b) in FINGER_RGB.items()]
        + ['<link name="world_base">' + _inertial(1.0, "0 0 0", 4.1667e-6, 4.1667e-6, 4.1667e-6) + '</link>',
           '<link name="mount">' + _inertial(0.0) + '</link>',
           _fixed("world_base", "mount", f"0 0 {MOUNT_HEIGHT}", MOUNT_YAW)]
        + [_finger(f, visual_dir) for f in FINGERS]
        + ['</robot>'])


# ------------------------------ lighter meshes for rendering ------------------------------
def read_stl(path: str) -> np.ndarray:
    """Triangles [T, 3 corners, 3] of a binary STL file."""
    with open(path, "rb") as f:
        data = f.read()
    n = struct.unpack("<I", data[80:84])[0]
    rec = np.frombuffer(data[84:84 + 50 * n], np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")]))
    return rec["v"].astype(np.float64)


def write_stl(path: str, tri: np.ndarray):
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    rec = np.zeros(len(tri), np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")]))
    rec["normal"], rec["v"] = n, tri
    with open(path, "wb") as f:
        f.write(b"\0" * 80 + struct.pack("<I", len(tri)) + rec.tobytes())


def cluster_vertices(tri: np.ndarray, cell: float) -> np.ndarray:
    """Mesh simplification by vertex clustering: the corners in one cube of side `cell` merge into their mean,
    and triangles that collapse are dropped. At the camera's ~6 mm per pixel of a 160x120 render, cell = 4 mm keeps every
    silhouette while cutting a link's triangles 3-7x."""
    v = tri.reshape(-1, 3)
    _, cluster = np.unique(np.floor(v / cell).astype(np.int64), axis=0, return_inverse=True)
    cluster = cluster.reshape(-1)
    count = np.bincount(cluster)
    mean = np.stack([np.bincount(cluster, v[:, i]) / count for i in range(3)], 1)
    faces = cluster.reshape(-1, 3)
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    return mean[np.unique(faces[keep], axis=0)]


_LIGHT_DIR = None


def light_meshes_dir(cell: float = 0.004) -> str:
    """A folder (made once per process) with every mesh of ASSETS, the fingers' simplified by cluster_vertices."""
    global _LIGHT_DIR
    if _LIGHT_DIR is None:
        out = tempfile.mkdtemp(prefix="trifinger_meshes_")
        atexit.register(shutil.rmtree, out, ignore_errors=True)
        for name in sorted(os.listdir(ASSETS)):
            if name.endswith(".stl"):
                tri = read_stl(os.path.join(ASSETS, name))
                write_stl(os.path.join(out, name), cluster_vertices(tri, cell) if len(tri) > 1000 else tri)
        _LIGHT_DIR = out
    return _LIGHT_DIR
