"""Tests of minizero/envs.py and reaching.py: gymnasium API, seeding, task rules driven by scripted controllers, masks."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import minizero.envs as E
from minizero.envs import make_env


@pytest.fixture(scope="module")
def lift():
    """One BlockLifting env for all its tests: creating a robosuite env takes seconds."""
    env = make_env("BlockLifting")
    yield env
    env.close()


_action_for = E.joints_to_action  # normalised ObjectReaching action whose joint targets are q


def _reach(env, cube: int, max_steps: int = 40):
    """Scripted controller: along a straight line from the tip to a point above cube `cube` (IK waypoints, 3 steps
    each, so the finger never sweeps through another cube), then down onto its centre. Returns the (reward,
    terminated, truncated, info) of the step that ended the episode, or None."""
    u = env.unwrapped
    centre, q, tip = u._cube_pos[cube], u.joint_positions(), u.tip_position()
    hover = centre + [0.0, 0.0, 0.09]
    waypoints = [tip + (hover - tip) * s for s in np.linspace(0.1, 1.0, 10)] + [centre]
    for i, point in enumerate(waypoints):
        q = E.finger_ik(point, q0=q)                 # each waypoint on the previous one's elbow branch
        for _ in range(3 if i < len(waypoints) - 1 else max_steps):
            _, reward, terminated, truncated, info = env.step(_action_for(q))
            if terminated or truncated:
                return reward, terminated, truncated, info
    return None


# ---------------------------------------------------------------- API, names, actions
@pytest.mark.parametrize("name", ["ObjectReaching", "Shapes2D"])
def test_check_env_passes(name):
    env = make_env(name)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_check_env_passes_block_lifting(lift):
    check_env(lift.unwrapped, skip_render_check=True)


def test_unknown_name_lists_valid_ones():
    with pytest.raises(ValueError, match="ObjectReaching, BlockLifting, Shapes2D"):
        make_env("ObjectReacher")


@pytest.mark.parametrize("name,kw", [("ObjectReaching", {"max_steps": 0}), ("ObjectReaching", {"size": 0}),
                                     ("Shapes2D", {"max_steps": 0}), ("Shapes2D", {"size": 0}),
                                     ("Shapes2D", {"max_steps": -1}), ("BlockLifting", {"horizon": 0}),
                                     ("BlockLifting", {"size": -2})])
def test_an_impossible_size_or_time_limit_is_refused(name, kw):
    """Refused when the env is made (BlockLifting before robosuite is even imported), naming the value."""
    (key, value), = kw.items()
    with pytest.raises(ValueError, match=f"{key}={value}.*must be >= 1"):
        make_env(name, **kw)


@pytest.mark.parametrize("name", ["ObjectReaching", "Shapes2D"])
def test_observation_and_info_contract(name):
    env = make_env(name, size=48)
    obs, info = env.reset(seed=0)
    assert obs.shape == (48, 48, 3) and obs.dtype == np.uint8
    assert info["segmentation"].shape == (48, 48) and np.issubdtype(info["segmentation"].dtype, np.integer)
    assert info["is_success"] is False
    obs, *_, info = env.step(env.action_space.sample())
    assert obs.shape == (48, 48, 3) and "segmentation" in info and "is_success" in info
    env.close()


def test_bad_continuous_actions_raise():
    env = make_env("ObjectReaching")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(4))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([0.0, np.nan, 0.0]))
    env.close()


def test_bad_discrete_actions_raise():
    env = make_env("Shapes2D")
    env.reset(seed=0)
    for bad in (16, -1, np.array([1, 2]), float("nan"), 2.5):
        with pytest.raises(ValueError, match="integer in"):
            env.unwrapped.step(bad)
    env.close()


def test_bad_block_lifting_actions_raise(lift):
    lift.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        lift.step(np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        lift.step(np.array([0.0, 0.0, np.nan, 0.0]))


# ---------------------------------------------------------------- seeding
@pytest.mark.parametrize("name", ["ObjectReaching", "Shapes2D"])
def test_seed_reproduces_first_observation_and_layout(name):
    a, b = make_env(name), make_env(name)
    obs_a, info_a = a.reset(seed=7)
    obs_b, info_b = b.reset(seed=7)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(info_a["segmentation"], info_b["segmentation"])
    obs_c, _ = b.reset(seed=8)
    assert not np.array_equal(obs_a, obs_c)
    if name == "ObjectReaching":
        a.reset(seed=7)
        b.reset(seed=7)
        np.testing.assert_array_equal(a.unwrapped._cube_pos, b.unwrapped._cube_pos)
        assert a.unwrapped._target == b.unwrapped._target
    a.close()
    b.close()


def test_seed_reproduces_block_lifting(lift):
    first, _ = lift.reset(seed=3)
    cube = lift.unwrapped._env.sim.data.body_xpos[lift.unwrapped._env.cube_body_id].copy()
    again, _ = lift.reset(seed=3)
    np.testing.assert_array_equal(first, again)
    np.testing.assert_allclose(lift.unwrapped._env.sim.data.body_xpos[lift.unwrapped._env.cube_body_id], cube)
    other, _ = lift.reset(seed=4)
    assert not np.array_equal(first, other)


# ---------------------------------------------------------------- ObjectReaching task
def test_forward_kinematics_matches_simulator():
    env = make_env("ObjectReaching")
    env.reset(seed=0)
    for _ in range(5):
        env.step(env.action_space.sample())
        u = env.unwrapped
        np.testing.assert_allclose(E.fingertip_position(u.joint_positions()), u.tip_position(), atol=1e-6)
    env.close()


def test_every_sampled_cube_can_be_touched():
    """CausalWorld's finger hangs from 0.34 m: some far cube centres lie a few mm out of its reach, but every cube
    of the sampling region can be touched (the nearest fingertip well inside the touch threshold)."""
    rng = np.random.default_rng(0)
    cubes = np.concatenate([E.sample_cube_positions(rng) for _ in range(40)])        # [160, 3]
    # and the far edge of the sampling region, where reaching is hardest
    angles = np.linspace(*E.CUBE_ANGLES, 12)
    edge = np.stack([E.CUBE_MAX_RADIUS * np.cos(angles), E.CUBE_MAX_RADIUS * np.sin(angles), np.full(12, E.CUBE_Z)], 1)
    errors = []
    for c in np.concatenate([cubes, edge]):
        q = E.finger_ik(c, restarts=20)
        assert np.all(q >= E.JOINT_LOW) and np.all(q <= E.JOINT_HIGH)
        errors.append(np.abs(E.fingertip_position(q) - c).mean())
    assert max(errors) < 0.75 * E.REACH_THRESHOLD
    assert np.mean(np.array(errors) < 1e-3) > 0.6                                   # most centres exactly


def test_cubes_do_not_overlap():
    rng = np.random.default_rng(1)
    for _ in range(50):
        p = E.sample_cube_positions(rng)
        gaps = np.abs(p[:, None, :2] - p[None, :, :2]).max(-1) + np.eye(4)           # [4, 4] Chebyshev distance
        assert gaps.min() >= E.CUBE_GAP


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_touching_target_gives_reward_one_and_ends(seed):
    env = make_env("ObjectReaching")
    env.reset(seed=seed)
    out = _reach(env, env.unwrapped._target)
    assert out is not None, "scripted controller never ended the episode"
    reward, terminated, truncated, info = out
    assert (reward, terminated, truncated, info["is_success"]) == (1.0, True, False, True)
    tip, centre = env.unwrapped.tip_position(), env.unwrapped._cube_pos[env.unwrapped._target]
    assert np.abs(tip - centre).mean() < E.REACH_THRESHOLD
    env.close()


@pytest.mark.parametrize("seed", [0, 1])
def test_touching_distractor_first_ends_with_zero(seed):
    env = make_env("ObjectReaching")
    env.reset(seed=seed)
    distractor = (env.unwrapped._target + 1) % 4
    reward, terminated, truncated, info = _reach(env, distractor)
    assert (reward, terminated, truncated, info["is_success"]) == (0.0, True, False, False)
    env.close()


def test_peek_predicts_the_step_and_leaves_the_episode_as_it_was():
    env, twin = make_env("ObjectReaching"), make_env("ObjectReaching")
    env.reset(seed=3), twin.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(6):
        a = rng.uniform(-1, 1, 3).astype(np.float32)
        for b in rng.uniform(-1, 1, (3, 3)).astype(np.float32):  # peeks at other actions change nothing
            env.unwrapped.peek(b)
        r, hit, touched, obs_peek, _ = env.unwrapped.peek(a, observe=True)
        obs, reward, term, trunc, info = env.step(a)
        obs2, reward2, *_ = twin.step(a)
        assert (r, hit) == (reward, info["is_success"]) and touched == term
        np.testing.assert_array_equal(obs_peek, obs)
        np.testing.assert_array_equal(obs, obs2)               # the peeked env follows the untouched twin
        if term:
            break
    # the IK action for the target takes ~10 steps to get there: 40 peeks never arrive, 40 steps do
    env.reset(seed=0)
    a = _action_for(E.finger_ik(env.unwrapped._cube_pos[env.unwrapped._target]))
    assert not any(env.unwrapped.peek(a)[1] for _ in range(40))
    assert any(env.step(a)[4]["is_success"] for _ in range(40))
    env.close(), twin.close()


def test_object_reaching_truncates_at_125_steps():
    env = make_env("ObjectReaching")
    env.reset(seed=0)
    hold = _action_for(E.JOINTS_RAISED)             # stay in the raised start pose, touching nothing
    for t in range(1, 126):
        _, reward, terminated, truncated, _ = env.step(hold)
        assert not terminated and reward == 0.0
        assert truncated == (t == 125)
    env.close()


def test_object_reaching_masks_cover_each_object():
    """Mask ids: 0 stage, 1 the moving (green) finger, 2..5 the cubes, 6 and 7 the fixed red and blue fingers."""
    env = make_env("ObjectReaching", size=64)
    for seed in range(4):
        obs, info = env.reset(seed=seed)
        seg, px = info["segmentation"], obs.astype(float)
        assert set(np.unique(seg)) == {0, 1, 2, 3, 4, 5, 6, 7}
        for i in range(4):
            pixels = px[seg == 2 + i]                                      # [n, 3] colours under cube i's mask
            assert len(pixels) >= 16, "cube too small to see"
            blue = pixels[:, 2] > pixels[:, :2].max(1) + 40
            assert blue.mean() > 0.9 if i == env.unwrapped._target else blue.mean() < 0.1
        for sid, channel in ((1, 1), (6, 0), (7, 2)):                     # green, red, blue fingers
            pixels = px[seg == sid]
            dominant = pixels[:, channel] > np.delete(pixels, channel, 1).max(1) + 30
            assert len(pixels) >= 10 and dominant.mean() > 0.6
        stage = px[seg == 0]
        saturated = stage.max(1) - stage.min(1) > 100   # no coloured object left unmasked (one cube: ~1 % of it)
        assert saturated.mean() < 0.004
    env.close()


def _blue_cubes(obs, seg) -> int:
    """How many of the 4 cubes look blue: over 90 % of the pixels under their mask blue-dominant."""
    pixels = [obs[seg == 2 + i].astype(float) for i in range(4)]
    return sum(int((px[:, 2] > px[:, :2].max(1) + 40).mean() > 0.9) for px in pixels)


@pytest.mark.parametrize("mode", ["cubes", "cubes+finger", "all"])
def test_object_reaching_randomized_colors_vary_the_look_not_the_masks(mode):
    """randomize_colors (slot-pretraining data only): the cube colours (and the moving finger's, and the table's, as
    the mode says) change between resets, so the scene no longer holds exactly one blue cube; masks, layout and the
    seed's reproducibility stay. The default env always looks the same."""
    plain, rand = make_env("ObjectReaching"), make_env("ObjectReaching", randomize_colors=mode)
    floors, fingers, blues, plain_looks = set(), set(), set(), set()
    for seed in range(12):
        obs, info = rand.reset(seed=seed)
        seg = info["segmentation"]
        assert set(np.unique(seg)) == {0, 1, 2, 3, 4, 5, 6, 7}
        floors.add(tuple(np.median(obs[56:, 24:40].reshape(-1, 3), 0)))   # the table in front
        fingers.add(tuple(np.median(obs[seg == 1], 0)))
        blues.add(_blue_cubes(obs, seg))
        base, base_info = plain.reset(seed=seed)
        np.testing.assert_array_equal(seg, base_info["segmentation"])            # same layout, same masks
        assert _blue_cubes(base, base_info["segmentation"]) == 1
        plain_looks.add((tuple(np.median(base[56:, 24:40].reshape(-1, 3), 0)),
                         tuple(np.median(base[base_info["segmentation"] == 1], 0))))
        if seed < 3:
            again, _ = rand.reset(seed=seed)
            np.testing.assert_array_equal(again, obs)                             # seeded like the layout
    assert len(plain_looks) == 1
    (plain_floor, plain_finger), = plain_looks
    assert blues - {1}, f"every randomised scene still has exactly one blue cube: {blues}"
    if mode == "all":
        assert len(floors) >= 5 and plain_floor in floors                         # the task's look is one of them
    else:
        assert floors == {plain_floor}
    if mode == "cubes":
        assert fingers == {plain_finger}
    else:
        assert len(fingers) >= 5 and plain_finger in fingers
    rand.close(), plain.close()
    with pytest.raises(ValueError, match="valid: none, cubes, cubes\\+finger, all"):
        E.ObjectReachingEnv(randomize_colors="yes")


def test_object_reaching_object_states_are_the_simulator_s():
    """info["object_state"] (train.py --slots state): finger row = tip, joints and their velocities; cube rows =
    centres and colours, in mask-id order, the target the only blue one."""
    env = make_env("ObjectReaching")
    env.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(3):
        _, _, term, _, info = env.step(_action_for(E.JOINTS_RAISED + rng.uniform(-0.6, 0.6, 3)))  # high up
        u, s = env.unwrapped, info["object_state"]
        assert s.shape == (5, 14) and s.dtype == np.float32 and not term
        np.testing.assert_allclose(s[0, 2:5], 10 * u.tip_position(), atol=1e-5)
        np.testing.assert_allclose(s[0, 8:11], u.joint_positions(), atol=1e-5)
        velocity = u._sim.joint_states()[1][3:6]                             # the moving finger's
        assert np.abs(velocity).max() > 0.1                                   # the finger is moving
        np.testing.assert_allclose(s[0, 11:14], velocity / 10, atol=1e-5)
        np.testing.assert_allclose(s[1:, 2:5], 10 * u._cube_pos, atol=1e-5)
        assert (s[:, 0] == [1, 0, 0, 0, 0]).all() and (s[:, 1] == [0, 1, 1, 1, 1]).all()
        blue = (s[1:, 7] == 1) & (s[1:, 5:7] == 0).all(1)
        assert blue.tolist() == [i == u._target for i in range(4)]
    env.close()


# ---------------------------------------------------------------- Shapes2D rules
def _place(env, positions):
    env.unwrapped._pos = np.array(positions)


def test_shapes2d_rules():
    env = make_env("Shapes2D")
    env.reset(seed=0)
    _place(env, [(2, 1), (0, 0), (4, 4), (3, 3), (2, 2)])                   # object 4 is the goal
    _, reward, terminated, _, info = env.step(0 * 4 + 3)                     # object 0 right, into the goal
    assert reward == pytest.approx(0.99) and not terminated
    assert 1 not in info["segmentation"] and 5 in info["segmentation"]
    _, reward, *_ = env.step(0 * 4 + 3)                                      # removed object: step cost only
    assert reward == pytest.approx(-0.01)
    _, reward, *_ = env.step(1 * 4 + 2)                                      # object 1 up, into the wall
    assert reward == pytest.approx(-0.11) and (env.unwrapped._pos[1] == (0, 0)).all()
    _place(env, [(-1, -1), (0, 0), (0, 1), (3, 3), (2, 2)])
    _, reward, *_ = env.step(1 * 4 + 3)                                      # object 1 right, into object 2
    assert reward == pytest.approx(-0.11) and (env.unwrapped._pos[1] == (0, 0)).all()
    _, reward, *_ = env.step(1 * 4 + 0)                                      # object 1 down, free cell
    assert reward == pytest.approx(-0.01) and (env.unwrapped._pos[1] == (1, 0)).all()
    _place(env, [(-1, -1), (-1, -1), (-1, -1), (2, 3), (2, 2)])
    _, reward, terminated, truncated, info = env.step(3 * 4 + 1)             # last object left, into the goal
    assert reward == pytest.approx(0.99) and terminated and not truncated and info["is_success"]
    env.close()


def test_shapes2d_truncates_at_100_steps():
    env = make_env("Shapes2D")
    env.reset(seed=0)
    _place(env, [(0, 0), (4, 4), (4, 0), (0, 4), (2, 2)])
    for t in range(1, 101):
        *_, terminated, truncated, _ = env.step(0 * 4 + 2)                   # object 0 bumps the top wall
        assert not terminated and truncated == (t == 100)
    env.close()


def test_shapes2d_masks_are_exactly_the_drawn_objects():
    env = make_env("Shapes2D")
    obs, info = env.reset(seed=3)
    seg = info["segmentation"]
    assert set(np.unique(seg)) == {0, 1, 2, 3, 4, 5}
    np.testing.assert_array_equal(seg > 0, obs.any(-1))
    for i in range(1, 6):
        np.testing.assert_array_equal(obs[seg == i], np.broadcast_to(E.SHAPE_COLORS[i - 1], obs[seg == i].shape))
    env.close()


# ---------------------------------------------------------------- BlockLifting
def test_block_lifting_masks_and_scripted_lift(lift):
    u = lift.unwrapped
    obs, info = lift.reset(seed=0)
    seg = info["segmentation"]
    assert set(np.unique(seg)) == {0, 1, 2}                                   # background, robot, cube
    cube = obs[seg == 2].astype(float)
    assert len(cube) >= 16 and (cube[:, 0] > cube[:, 1:].max(1)).mean() > 0.9  # the red cube
    assert not info["is_success"]
    sim = u._env.sim
    grip = sim.model.site_name2id("gripper0_right_grip_site")
    centre = sim.data.body_xpos[u._env.cube_body_id].copy()
    reward = 0.0
    for target, gripper, steps in [(centre + [0, 0, 0.06], -1, 30), (centre, -1, 20), (centre, 1, 8),
                                   (centre + [0, 0, 0.15], 1, 25)]:                # above, down, close, lift
        for _ in range(steps):
            delta = target - sim.data.site_xpos[grip]
            _, reward, terminated, truncated, info = lift.step(np.r_[np.clip(delta * 20, -1, 1), gripper])
            assert not terminated and not truncated
            if gripper == -1 and np.abs(delta).max() < 0.005:
                break
    assert info["is_success"] and reward > 0.9
    s = info["object_state"]                                    # --slots state: the lifted cube, held in the gripper
    np.testing.assert_allclose(s[0, 2:5], 10 * (sim.data.site_xpos[grip] - u._env.table_offset), atol=1e-5)
    np.testing.assert_allclose(s[1, 2:5], 10 * (sim.data.body_xpos[u._env.cube_body_id] - u._env.table_offset),
                               atol=1e-5)
    assert s[1, 4] > 0.5 and np.abs(s[0, 2:5] - s[1, 2:5]).max() < 0.3  # 5 cm up, the grip within 3 cm of its centre
    assert s.shape == (2, 14) and (s[:, :2] == np.eye(2)).all() and np.isclose(np.linalg.norm(s[1, 8:12]), 1)
    assert 0 < s[0, 8] < 4 and -4 < s[0, 9] < 0                 # the closed fingers' joints (cm), on a 4 cm cube


def test_block_lifting_truncates_at_horizon(lift):
    lift.reset(seed=1)
    for t in range(1, 126):
        *_, terminated, truncated, _ = lift.step(np.zeros(4))
        assert not terminated and truncated == (t == 125)


def test_block_lifting_randomized_scene_spreads_cube_and_arm_for_pretraining_frames(lift):
    """randomize_scene (slot-pretraining frames only): the cube lands anywhere within +-LIFT_SCENE_RANGE (the task's
    own placement keeps it within +-3 cm), the arm starts away from its rest pose, and episodes are 10 frames."""
    def starts(env):
        out = []
        for seed in range(12):
            _, info = env.reset(seed=seed)
            out.append((info["object_state"][1, 2:4] / 10.0, env.unwrapped._env.robots[0]._joint_positions.copy()))
        return np.array([c for c, _ in out]), np.array([q for _, q in out])
    cube, joints = starts(lift)
    data = E.collect_frames("BlockLifting", 30, seed=0, progress=False, randomize_scene=True)
    varied = make_env("BlockLifting", randomize_scene=True)
    try:
        vcube, vjoints = starts(varied)
    finally:
        varied.close()
    assert np.abs(cube).max() < 0.04 and np.abs(vcube).max() > 0.08 and np.abs(vcube).max() <= E.LIFT_SCENE_RANGE + 0.01
    assert vjoints.std(0).mean() > 5 * joints.std(0).mean()
    assert list(np.bincount(data["episode"])[:2]) == [E.LIFT_SCENE_HORIZON + 1] * 2
    with pytest.raises(ValueError, match="BlockLifting only"):
        E.collect_frames("Shapes2D", 5, randomize_scene=True)


# ---------------------------------------------------------------- collector
def test_collect_frames_layout():
    data = E.collect_frames("Shapes2D", 250, seed=0, progress=False)
    assert data["frames"].shape == (250, 64, 64, 3) and data["frames"].dtype == np.uint8
    assert data["masks"].shape == (250, 64, 64) and data["masks"].dtype == np.uint8
    ep = data["episode"]
    assert ep.dtype == np.int32 and ep[0] == 0 and set(np.diff(ep)) <= {0, 1} and ep[-1] >= 1
    lengths = np.bincount(ep)[:-1]                          # complete episodes: reset frame + <= 100 steps
    assert (lengths <= 101).all() and (lengths >= 2).all()
    np.testing.assert_array_equal(data["masks"] > 0, data["frames"].any(-1))


def test_collect_cli_writes_npz(tmp_path):
    out = tmp_path / "frames.npz"
    subprocess.run([sys.executable, "minizero/envs.py", "collect", "--env", "ObjectReaching", "--frames", "30",
                    "--out", str(out), "--size", "32"], check=True, capture_output=True,
                   cwd=Path(__file__).resolve().parents[1])
    data = np.load(out)
    assert data["frames"].shape == (30, 32, 32, 3) and data["masks"].shape == (30, 32, 32)
    assert data["episode"].shape == (30,) and data["masks"].max() == 7
    bad = subprocess.run([sys.executable, "minizero/envs.py", "collect", "--env", "Shapes2D", "--frames", "5",
                          "--out", str(tmp_path / "x.npz"), "--randomize-colors", "cubes"], capture_output=True,
                         text=True, cwd=Path(__file__).resolve().parents[1])
    assert bad.returncode == 2 and "ObjectReaching only" in bad.stderr and not (tmp_path / "x.npz").exists()


def test_object_reaching_prints_nothing_to_stdout():
    """pybullet's C code prints 'argv[0]=' on connect; reaching.py silences it so logs and notebooks stay clean."""
    code = "from minizero.envs import make_env; e = make_env('ObjectReaching'); e.reset(seed=0); print('done')"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout == "done\n"


def test_pd_torque_is_causalworld_s_law_on_every_finger():
    """tau = clip(clip(kp (q* - q) - kv qd, +-0.36) - ksafe qd, +-0.36), the same gains on each finger's 3 joints."""
    q_target, q, qd = np.zeros(9), np.full(9, -0.01), np.tile([1.0, -2.0, 3.0], 3)
    tau = E.pd_torque(q_target, q, qd).reshape(3, 3)
    inner = np.clip(10 * 0.01 - np.array([0.1, 0.3, 0.001]) * [1.0, -2.0, 3.0], -0.36, 0.36)
    expected = np.clip(inner - np.array([0.08, 0.08, 0.04]) * [1.0, -2.0, 3.0], -0.36, 0.36)
    np.testing.assert_allclose(tau, np.tile(expected, (3, 1)))
    assert np.abs(E.pd_torque(np.full(9, 3.0), np.zeros(9), np.zeros(9))).max() == 0.36      # the motor limit


def test_light_render_meshes_keep_each_finger_mesh_s_shape():
    """The render-only meshes (vertex clustering on 4 mm cells) have far fewer triangles, no vertex moved out of its
    4 mm cell's reach, and the same extent; a tiny cell keeps the mesh as it is."""
    from minizero import finger
    tri = finger.read_stl(os.path.join(finger.ASSETS, "middle_link.stl"))                 # [T, 3, 3]
    light = finger.cluster_vertices(tri, 0.004)
    assert len(light) < len(tri) / 3
    lo, hi = tri.reshape(-1, 3).min(0), tri.reshape(-1, 3).max(0)
    np.testing.assert_allclose(light.reshape(-1, 3).min(0), lo, atol=0.004)
    np.testing.assert_allclose(light.reshape(-1, 3).max(0), hi, atol=0.004)
    assert len(finger.cluster_vertices(tri, 1e-7)) == len(np.unique(np.sort(tri.reshape(len(tri), -1), 1), axis=0))


def test_object_reaching_frames_record_states_whose_fingertip_lands_on_the_finger_in_the_image():
    """collect_frames keeps info["object_state"]; camera_pixels puts the recorded fingertip on the finger's pixels
    (a wrong view, projection or axis order would put it metres, i.e. tens of pixels, away)."""
    data = E.collect_frames("ObjectReaching", 60, seed=4, progress=False)
    assert data["state"].shape == (60, 5, 14) and "state" not in E.collect_frames("Shapes2D", 5, progress=False)
    tips = E.camera_pixels(data["state"][:, 0, 2:5] / 10.0, 64)                     # dm -> m
    dist = [np.hypot(*(np.argwhere(m == E.SEG_FINGER)[:, ::-1] - tip).T).min()
            for m, tip in zip(data["masks"], tips) if (m == E.SEG_FINGER).any()]
    assert len(dist) > 50 and np.median(dist) < 1.0 and np.percentile(dist, 90) < 2.5
    assert tips.std(0).min() > 2.0                                                  # the tip moves over the frames


def test_object_reaching_reports_the_fingertip_pixel_on_the_finger():
    """info["fingertip_pixel"] (column, row) is camera_pixels of the simulator's fingertip and lands on the finger."""
    env = E.make_env("ObjectReaching")
    _, info = env.reset(seed=5)
    dist = []
    for _ in range(30):
        u, tip = env.unwrapped, info["fingertip_pixel"]
        np.testing.assert_allclose(tip, E.camera_pixels(u.tip_position()[None], 64)[0], atol=1e-4)
        finger = np.argwhere(info["segmentation"] == E.SEG_FINGER)[:, ::-1]
        if len(finger):
            dist.append(np.hypot(*(finger - tip).T).min())
        _, _, term, trunc, info = env.step(env.action_space.sample())
        if term or trunc:
            _, info = env.reset()
    assert len(dist) > 20 and np.median(dist) < 1.0
