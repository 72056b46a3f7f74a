"""The TriFinger Edu finger of Object Reaching (paper §5; envs.py builds the env around it): CausalWorld's joint
limits and PD gains, forward kinematics, inverse kinematics and the URDF pybullet loads.

An action a in [-1, 1]^3 asks for joint targets q* = JOINT_LOW + (a + 1) / 2 (JOINT_HIGH - JOINT_LOW); the env's PD
controller (torque-limited to MAX_TORQUE) pulls the joints there. In code: `fingertip_position(finger_ik(p))` is p
for a reachable point p. minizero.envs re-exports these names (envs.finger_ik, envs.JOINT_LOW, ...).
"""
import math

import numpy as np

# TriFinger Edu finger [robot-properties-fingers xacro/edu/fingeredu_macro.xacro, trifingeredu.urdf.xacro].
FINGER_HEIGHT = 0.283            # joint 1 above the floor (0.363 - 0.08)
FINGER_RADIUS = -0.0455          # finger base offset from the arena centre (-(0.0195 + 0.006 + 0.02))
FINGER_ANGLE = math.radians(120)  # the "120" finger = CausalWorld finger 1, the one that moves
JOINT_LOW = np.array([-1.57, -1.2, -3.0])   # CausalWorld TriFingerAction joint-position bounds that
JOINT_HIGH = np.array([1.0, 1.57, 3.0])     # actions in [-1, 1] map to (inside URDF +-pi/2, +-pi/2, +-pi)
JOINTS_RAISED = np.array([-1.56, -0.08, -2.7])  # start pose (CausalWorld joint_positions_raised)
KP = np.array([10.0, 10.0, 10.0])                # CausalWorld position gains,
KD = np.array([0.1, 0.3, 0.001]) + np.array([0.08, 0.08, 0.04])  # velocity gains + safety damping
MAX_TORQUE = 0.36                # N m, CausalWorld motor limit


def action_to_joints(action) -> np.ndarray:
    """The joint-position targets [3] an action in [-1, 1] asks for (CausalWorld's joint_positions mode)."""
    return JOINT_LOW + (np.asarray(action) + 1.0) / 2.0 * (JOINT_HIGH - JOINT_LOW)


def joints_to_action(q) -> np.ndarray:
    """The action [3] in [-1, 1] whose joint-position targets are q (the inverse of action_to_joints)."""
    return 2.0 * (np.asarray(q) - JOINT_LOW) / (JOINT_HIGH - JOINT_LOW) - 1.0


def _rot(axis: int, a: float) -> np.ndarray:
    """3x3 rotation by angle a about coordinate axis 0 (x), 1 (y) or 2 (z)."""
    c, s = math.cos(a), math.sin(a)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


FINGER_BASE = np.array([FINGER_RADIUS * math.cos(-FINGER_ANGLE), FINGER_RADIUS * math.sin(-FINGER_ANGLE),
                         FINGER_HEIGHT])
_FINGER_YAW = _rot(2, -FINGER_ANGLE)


def fingertip_position(q) -> np.ndarray:
    """World position [3] of the fingertip at joint angles q [3] (forward kinematics of the URDF)."""
    p = np.array([0.0, -0.03745, -0.16]) + _rot(1, q[2]) @ np.array([0.0, -0.008, -0.16])  # joint 3 -> tip
    p = np.array([0.0, -0.014, 0.0]) + _rot(1, q[1]) @ p                                   # joint 2
    return FINGER_BASE + _FINGER_YAW @ (_rot(0, -q[0]) @ p)      # joint 1 turns about -x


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


def _link(name, mass, com, visual, collision="", inertia="1e-5 1e-5 1e-5"):
    ixx, iyy, izz = inertia.split()
    return (f'<link name="{name}"><inertial><origin xyz="{com}"/><mass value="{mass}"/>'
            f'<inertia ixx="{ixx}" iyy="{iyy}" izz="{izz}" ixy="0" ixz="0" iyz="0"/></inertial>'
            f'{visual}{collision}</link>')


def _geom(kind, origin, geometry, material="", rpy="0 0 0"):
    mat = f'<material name="{material}"/>' if material else ""
    return f'<{kind}><origin xyz="{origin}" rpy="{rpy}"/><geometry>{geometry}</geometry>{mat}</{kind}>'


def _joint(name, parent, child, origin, axis, limit):
    return (f'<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{origin}"/><axis xyz="{axis}"/>'
            f'<limit lower="{-limit}" upper="{limit}" effort="{MAX_TORQUE}" velocity="100"/></joint>')


# Joint origins, axes, limits and masses are the FingerEdu URDF's; the links are drawn as capsules.
_CAPSULE_MID, _CAPSULE_LOW = '<capsule radius="0.013" length="0.14"/>', '<capsule radius="0.009" length="0.15"/>'
FINGER_URDF = "".join([
    '<robot name="finger_edu">',
    '<material name="light"><color rgba="0.85 0.85 0.88 1"/></material>',
    '<material name="dark"><color rgba="0.3 0.3 0.33 1"/></material>',
    _link("base", 0, "0 0 0", _geom("visual", "-0.03 0.0 0.035", '<box size="0.11 0.06 0.05"/>', "dark")),
    _link("upper", 0.14854, "-0.079 0 0", _geom("visual", "-0.02 -0.01 0", '<cylinder radius="0.02" length="0.07"/>',
                                               "dark", rpy="0 1.5708 0")),
    _link("middle", 0.14854, "0 -0.019 -0.079", _geom("visual", "0 -0.019 -0.08", _CAPSULE_MID, "light"),
          inertia="0.00041 0.00041 0.00003"),
    _link("lower", 0.0307, "0 -0.009 -0.089", _geom("visual", "0 -0.004 -0.08", _CAPSULE_LOW, "light"),
          _geom("collision", "0 -0.004 -0.08", _CAPSULE_LOW), inertia="0.00012 0.00012 0.000001"),
    _link("tip", 0.01, "0 0 0", _geom("visual", "0 0 0", '<sphere radius="0.012"/>', "dark"),
          _geom("collision", "0 0 0", '<sphere radius="0.011"/>')),
    _joint("joint_1", "base", "upper", "0 0 0", "-1 0 0", math.pi / 2),
    _joint("joint_2", "upper", "middle", "0 -0.014 0", "0 1 0", math.pi / 2),
    _joint("joint_3", "middle", "lower", "0 -0.03745 -0.16", "0 1 0", math.pi),
    '<joint name="lower_to_tip" type="fixed"><parent link="lower"/><child link="tip"/>'
    '<origin xyz="0 -0.008 -0.16"/></joint>',
    '</robot>'])
