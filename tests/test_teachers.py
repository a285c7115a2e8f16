"""Scripted teachers and the action distribution they return."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

from robotime.distributions import ActionDistribution, log_prob
from robotime.run.actors import rollout, teacher_actor
from robotime.tasks.ministack.env import MiniStackEnv
from robotime.spaces import batch_obs
from robotime.teachers.base import check_teacher
from robotime.teachers.registry import make_teacher


def _random_states(n=30):
    env, rng = MiniStackEnv(triplet="train"), np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    states = []
    for i in range(n):
        obs, *_ = env.step(rng.uniform([-1, -1, -1, -1, 0], 1).astype(np.float32))
        states.append(obs)
    return {k: np.stack([s[k] for s in states]) for k in states[0]}


@pytest.mark.parametrize("name", ["mastery", "generalization"])
def test_teacher_distribution_is_valid_at_arbitrary_states(name):
    obs = _random_states()
    dist = make_teacher("ministack", name, "1")(obs)
    assert dist.mean.shape == (30, 4) and dist.gripper_logits.shape == (30, 2)
    mode = dist.mode()
    assert np.all(mode[:, :4] >= -1) and np.all(mode[:, :4] <= 1) and set(np.unique(mode[:, 4])) <= {0.0, 1.0}
    samples = dist.sample(np.random.default_rng(1))
    lp = dist.log_prob(samples)
    assert lp.shape == (30,) and np.all(np.isfinite(lp))
    assert np.all(dist.log_prob(mode) >= lp - 1e-5)  # the mode is at least as likely as any sample


def test_teacher_is_markovian():
    obs = _random_states(10)
    teacher = make_teacher("ministack", "generalization", "2")
    batched = teacher(obs)
    for i in range(10):
        single = teacher({k: v[i:i + 1] for k, v in obs.items()})
        np.testing.assert_allclose(single.mean[0], batched.mean[i])
    np.testing.assert_allclose(teacher(obs).mean, batched.mean)


def test_log_prob_matches_the_gaussian_and_categorical_by_hand():
    params = {"mean": np.zeros((1, 4)), "std": np.full((1, 4), 0.5), "gripper_logits": np.log([[0.25, 0.75]])}
    action = np.array([[0.5, 0.0, 0.0, 0.0, 1.0]])
    gauss = 4 * (-np.log(0.5) - 0.5 * np.log(2 * np.pi)) - 0.5 * 1.0
    np.testing.assert_allclose(log_prob(params, action), gauss + np.log(0.75), rtol=1e-6)


def test_distribution_rejects_bad_parameters():
    with pytest.raises(ValueError, match="std"):
        ActionDistribution(np.zeros((1, 4)), np.zeros((1, 4)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="gripper_logits"):
        ActionDistribution(np.zeros((1, 4)), np.ones((1, 4)), np.zeros((1, 3)))


def test_teacher_needs_privileged_state_and_says_so():
    env = MiniStackEnv(obs_mode="vision", image_size=16)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="obs_mode='state' or 'both'"):
        make_teacher("ministack", "mastery", "1")(batch_obs(obs))


class _Wanders:
    """A ministack teacher whose arm mean is ``reach`` in dimension 2 from step ``at`` of an episode."""

    def __init__(self, reach: float, at: int = 0):
        self.reach, self.at = reach, at

    def __call__(self, obs):
        n = len(obs["proprio"])
        mean = np.zeros((n, 4), np.float32)
        mean[self.at:, 2] = self.reach  # a batch of one step, or an episode's steps in order
        return ActionDistribution(mean, np.full((n, 4), 0.2, np.float32), np.zeros((n, 2), np.float32))


def test_a_teacher_out_of_its_units_is_refused_before_an_episode_is_stored_naming_the_dimension():
    env = MiniStackEnv(triplet="4", episode_steps=6)
    obs, _ = env.reset(seed=0)
    check_teacher(_Wanders(1.0), env, obs)  # the bounds themselves are the policy's
    with pytest.raises(ValueError, match=r"mean action is 5 in dimension 2 at the first observation, outside \[-1, "
                                         r"1\]: a teacher speaks in the policy's units"):
        check_teacher(_Wanders(5.0), env, obs)
    student = lambda o: (np.zeros(5, np.float32), _Wanders(0.0)(batch_obs(o)))  # noqa: E731
    with pytest.raises(ValueError, match="mean action is -1.5 in dimension 2 at step 3 of an episode"):
        rollout(env, student, _Wanders(-1.5, at=3), seed=0)  # the teacher relabels the student's episode
    with pytest.raises(ValueError, match="std must be positive in every dimension; dimension 1 has std 0"):
        ActionDistribution(np.zeros((1, 4)), np.float32([[0.1, 0.0, 0.1, 0.1]]), np.zeros((1, 2)))


def test_check_teacher_rejects_a_mismatched_action_space():
    env = MiniStackEnv()
    obs, _ = env.reset(seed=0)
    teacher = make_teacher("ministack", "mastery", "1")
    check_teacher(teacher, env, obs)
    env.action_space = gym.spaces.Box(-1, 1, (7,), np.float32)
    with pytest.raises(ValueError, match="action space"):
        check_teacher(teacher, env, obs)


def test_rollout_stores_behaviour_and_teacher_for_every_step():
    env = MiniStackEnv(triplet="4")
    teacher = make_teacher("ministack", "mastery", "4")
    ep = rollout(env, teacher_actor(teacher, np.random.default_rng(0)), teacher, seed=5, teacher_is_behaviour=True)
    T = len(ep["actions"])
    assert ep["obs"]["proprio"].shape[0] == T + 1
    assert ep["behaviour"]["mean"].shape == ep["teacher"]["mean"].shape == (T, 4)
    relabelled = teacher({k: v[:-1] for k, v in ep["obs"].items()})
    np.testing.assert_allclose(relabelled.mean, ep["teacher"]["mean"], rtol=1e-6)


def test_unknown_teacher_is_a_clear_error():
    with pytest.raises(ValueError, match="mastery"):
        make_teacher("ministack", "expert", "1")


def test_a_teacher_variant_changes_only_what_its_knob_changes():
    """``ScriptedTeacher(name, knobs)``: placement_turn 0 is the named teacher; a turn moves
    the place target, so the carrying commands change, and nothing before the grasp."""
    from robotime.teachers.scripted import TEACHERS, ScriptedTeacher

    env, named = MiniStackEnv(triplet="2"), ScriptedTeacher("generalization")
    same = ScriptedTeacher("generalization", dataclasses.replace(TEACHERS["generalization"], placement_turn=0.0))
    turned = ScriptedTeacher("generalization", dataclasses.replace(TEACHERS["generalization"], placement_turn=3.0))
    obs, _ = env.reset(seed=3)
    before, carrying = [], []
    for _ in range(100):
        (carrying if obs["proprio"][5] > 0.5 else before).append(obs)
        obs, *_ = env.step(named(batch_obs(obs)).mode()[0])
    assert len(carrying) > 5
    for states, changes in ((before, False), (carrying, True)):
        batch = {k: np.stack([s[k] for s in states]) for k in states[0]}
        np.testing.assert_array_equal(same(batch).mean, named(batch).mean)
        assert np.any(np.abs(turned(batch).mean - named(batch).mean) > 1e-3) == changes


def test_yaw_hold_turns_a_misaligned_grasp_where_it_is_instead_of_rising():
    """Over red, the named teacher rises to the hover height while its grasp yaw is far
    off; with ``yaw_hold`` it stops the descent and turns where it is (a student, which
    must infer the yaw error from the objects' poses, then meets "hold" instead of "rise"
    beside "descend"). An x-y error sends both back up."""
    from robotime.teachers.scripted import TEACHERS, ScriptedTeacher, _wrap_half_pi

    env, named = MiniStackEnv(triplet="2"), ScriptedTeacher("generalization")
    holding = ScriptedTeacher("generalization", dataclasses.replace(TEACHERS["generalization"], yaw_hold=True))
    obs, _ = env.reset(seed=0)
    red, green = obs["objects"][:7], obs["objects"][7:14]
    red_top = red[2] + obs["object_sizes"][2]
    grasp_yaw = named._grasp_yaw(red, obs["object_sizes"][:3], green)

    def command(teacher: ScriptedTeacher, dx: float, height: float, yaw_off: float) -> np.ndarray:
        state = {k: v.copy() for k, v in obs.items()}
        state["proprio"][:3] = red[:3] + [dx, 0.0, red_top + height - red[2]]
        state["proprio"][3] = _wrap_half_pi(grasp_yaw + yaw_off)
        state["previous_action"][:] = 0.0
        return teacher(batch_obs(state)).mean[0]

    for height in (-0.01, 0.0, 0.02):
        for teacher in (named, holding):
            assert command(teacher, 0.0, height, 0.0)[2] < -0.3  # aligned: descend
            assert command(teacher, 0.02, height, 0.0)[2] > 0.3  # off in x-y: rise to the hover height
        assert command(named, 0.0, height, 1.0)[2] > 0.3  # yaw off: the named teacher rises
        turning = command(holding, 0.0, height, 1.0)
        assert abs(turning[2]) < 0.05 and abs(turning[3]) > 0.5  # yaw_hold: holds the height and turns
    assert command(holding, 0.0, 0.06, 1.0)[2] < -0.3  # above the hover height it still comes down to it


def test_grasp_yaw_error_is_the_turn_still_needed_to_the_teachers_grasp_yaw():
    """Per state of a batch, unsigned; the wrist never turns past +-pi/2, so a grasp yaw just
    beyond that limit is the long way round."""
    from robotime.teachers.scripted import ScriptedTeacher

    env, teacher = MiniStackEnv(triplet="2"), ScriptedTeacher("generalization")
    obs, _ = env.reset(seed=0)
    grasp_yaw = teacher._grasp_yaw(obs["objects"][:7], obs["object_sizes"][:3], obs["objects"][7:14])
    toward_zero = -np.sign(grasp_yaw)
    states = []
    for wrist in (grasp_yaw, grasp_yaw + 0.3 * toward_zero, grasp_yaw + 0.5 * toward_zero):
        state = {k: v.copy() for k, v in obs.items()}
        state["proprio"][3] = wrist
        states.append(state)
    batch = {k: np.stack([s[k] for s in states]) for k in obs}
    np.testing.assert_allclose(teacher.grasp_yaw_error(batch), [0.0, 0.3, 0.5], atol=1e-5)
    far_side = {k: v.copy() for k, v in obs.items()}
    far_side["proprio"][3] = toward_zero * np.pi / 2  # the equivalent grasp is pi/2 - |grasp_yaw| on, past the limit
    np.testing.assert_allclose(teacher.grasp_yaw_error(batch_obs(far_side))[0], np.pi / 2 + abs(grasp_yaw), atol=1e-5)


def test_grip_lead_switches_the_gripper_before_the_arm_comes_to_rest():
    """``grip_lead``: over red the teacher closes from that much higher, while it still
    descends; the named teacher closes only where its descent ends."""
    from robotime.teachers.scripted import TEACHERS, ScriptedTeacher

    env, named = MiniStackEnv(triplet="2"), ScriptedTeacher("generalization")
    leading = ScriptedTeacher("generalization", dataclasses.replace(TEACHERS["generalization"], grip_lead=0.009))
    obs, _ = env.reset(seed=0)
    red = obs["objects"][:7]
    red_bottom = red[2] - obs["object_sizes"][2]
    grasp_yaw = named._grasp_yaw(red, obs["object_sizes"][:3], obs["objects"][7:14])
    state = {k: v.copy() for k, v in obs.items()}
    state["proprio"][:4] = [red[0], red[1], max(red_bottom, 0.0) + 0.006 + 0.007, grasp_yaw]
    state["previous_action"][:] = 0.0
    assert named(batch_obs(state)).mode()[0, 4] == 0.0 and named(batch_obs(state)).mean[0, 2] < -0.3
    assert leading(batch_obs(state)).mode()[0, 4] == 1.0 and leading(batch_obs(state)).mean[0, 2] < -0.3
    # carrying red over blue: the release descent aims grip_lead lower; both let go at the same height
    from robotime.teachers.scripted import PLACEMENT_DIRECTION

    knobs, blue, sizes = TEACHERS["generalization"], obs["objects"][14:21], obs["object_sizes"]
    blue_top = blue[2] + sizes[8]
    for above, lets_go in ((0.005, False), (0.001, True)):
        carrying = {k: v.copy() for k, v in obs.items()}
        red_xyz = np.append(blue[:2] + knobs.placement_error * PLACEMENT_DIRECTION,
                            blue_top + knobs.release_gap + above + sizes[2])
        carrying["objects"][:3] = red_xyz
        carrying["proprio"][:6] = [*red_xyz, grasp_yaw, 0.04, 1.0]
        carrying["previous_action"][4] = 1.0
        plain, lead = named(batch_obs(carrying)), leading(batch_obs(carrying))
        assert plain.mode()[0, 4] == lead.mode()[0, 4] == float(not lets_go)
        assert lead.mean[0, 2] < plain.mean[0, 2] - 0.3
