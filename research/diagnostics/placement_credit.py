"""What a better placement is worth on a ministack triplet, and whether a run's critic sees it.

Three measurements, each on the evaluation seeds of ``--seed`` (100 episodes by default):

1. **Teacher knobs.** The named teacher's mode policy with each of its imperfections
   (``TeacherKnobs``) removed in turn: which one costs the success.
2. **Ground truth of a placement shift.** The teacher's mode policy with its x-y
   command shifted by ``delta`` (in action units; the teacher's own arm std is 0.25)
   toward blue's centre line: along blue's narrower horizontal axis for a box with
   unequal sides, straight toward blue's centre otherwise. Once at every step while it
   carries red within ``--near`` of blue ("sustained"), and once only at the last step
   before it lets go ("last step": the episode replayed from its seed, which is
   deterministic). The last step is what a one-step advantage can see: the teacher's
   feedback undoes an earlier shift toward its own, offset, target.
   The teacher episodes' success is also tabulated by how far from blue's centre line it
   lets red go, and that distance correlated with the one that blue's yaw alone gives
   through the teacher's constant placement error (its projection on blue's narrow axis):
   a critic trained on the teacher's episodes can read the outcome off blue's yaw.
3. **The run's critic** (optional ``--run``, a finished run directory): at the same
   states of teacher episodes, Q(s, a + delta) - Q(s, a) for the teacher's mode action
   a and each shift, at all carrying-near-blue steps and at the last step before the
   release; and, at that last step, Q(s moved, a) - Q(s, a) with the pinch and red moved
   as far toward the centre line as the shift would move them (1.5 cm per action unit).
   A critic that sees the gain gives positive differences of a size that matters
   against the run's temperature eta (the weights are exp(Q / eta - Z)); the critic's
   mean Q at the last step of the episodes that succeed and of those that fail gives the
   scale.

Prints the numbers and writes ``research/results/placement_credit/<name>.json`` (or ``--out``).

    python research/diagnostics/placement_credit.py --triplet 2 --run research/results/rcrr_budget/r-crr/budget=1000/s0
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from robotime.distributions import ActionDistribution
from robotime.run.actors import rollout
from robotime.run.evaluate import eval_seed, evaluate
from robotime.tasks.ministack.env import yaw_of
from robotime.tasks.registry import make_env
from robotime.teachers import scripted
from robotime.spaces import batch_obs

RESULTS = Path(__file__).parents[1] / "results" / "placement_credit"
DELTAS = (0.25, 0.5, 1.0)
OFFSET_BINS = ((0.0, 0.005), (0.005, 0.01), (0.01, 0.015), (0.015, 0.02), (0.02, 1.0))
RED, BLUE = 0, 2


def knob_variants(knobs: scripted.TeacherKnobs) -> dict[str, scripted.TeacherKnobs]:
    """The teacher as it is, and with each imperfection removed in turn (the release at the
    mastery teacher's 6 mm above blue)."""
    zero = {"yaw error": {"yaw_bias": 0.0, "yaw_error": 0.0}, "placement error": {"placement_error": 0.0},
            "high release": {"release_gap": 0.006, "release_error": 0.0}, "slowness": {"slowness": 0.0}}
    return {"as it is": knobs, **{f"no {name}": dataclasses.replace(knobs, **change) for name, change in zero.items()}}


def centre_direction(obs: dict[str, np.ndarray], half_extents: np.ndarray) -> np.ndarray:
    """Unit x-y direction from red toward blue's centre line (module docstring)."""
    poses = obs["objects"][:21].reshape(3, 7)
    offset = poses[RED, :2] - poses[BLUE, :2]
    if half_extents[0] != half_extents[1]:
        yaw = float(yaw_of(poses[BLUE, 3:7])) + (0.0 if half_extents[0] < half_extents[1] else np.pi / 2)
        axis = np.array([np.cos(yaw), np.sin(yaw)])
        return -np.sign(offset @ axis) * axis
    return -offset / max(float(np.linalg.norm(offset)), 1e-9)


def centre_line_offset(obs: dict[str, np.ndarray]) -> float:
    """Red's x-y distance (m) from blue's centre line (``centre_direction``'s sense)."""
    poses = obs["objects"][:21].reshape(3, 7)
    offset = poses[RED, :2] - poses[BLUE, :2]
    return float(-(offset @ centre_direction(obs, obs["object_sizes"].reshape(3, 3)[BLUE])))


def moved_toward_centre(obs: dict[str, np.ndarray], distance: float) -> dict[str, np.ndarray]:
    """The observation with the pinch and red (held) ``distance`` m nearer blue's centre line:
    positions, and the other objects' positions relative to the pinch (``env.py``'s layout)."""
    shift = distance * centre_direction(obs, obs["object_sizes"].reshape(3, 3)[BLUE])
    moved = {k: v.copy() for k, v in obs.items()}
    moved["proprio"][:2] += shift
    moved["objects"][7 * RED:7 * RED + 2] += shift
    for other in (1, BLUE):
        moved["objects"][21 + 3 * other:21 + 3 * other + 2] -= shift
    return moved


def carrying_near_blue(obs: dict[str, np.ndarray], near: float) -> bool:
    poses = obs["objects"][:21].reshape(3, 7)
    return bool(obs["proprio"][5] > 0.5 and np.linalg.norm(poses[RED, :2] - poses[BLUE, :2]) < near)


def teacher_episode(env, teacher: scripted.ScriptedTeacher, reset_seed: int, near: float, delta: float = 0.0,
                    shift_at: int | None = None) -> tuple[bool, int | None, list[dict], np.ndarray]:
    """One episode (``robotime.run.actors.rollout``) of the teacher's mode policy, its x-y
    command shifted by ``delta`` toward blue's centre line at step ``shift_at`` (None: at
    every step carrying red near blue). Returns (success, index of the last step before
    the release or None, the observations, the actions)."""
    steps = 0

    def act(obs: dict[str, np.ndarray]) -> tuple[np.ndarray, ActionDistribution]:
        nonlocal steps
        dist = teacher(batch_obs(obs))
        action = dist.mode()[0].copy()
        if delta and (steps == shift_at if shift_at is not None else carrying_near_blue(obs, near)):
            direction = centre_direction(obs, obs["object_sizes"].reshape(3, 3)[BLUE])
            action[:2] = np.clip(action[:2] + delta * direction, -1.0, 1.0)
        steps += 1
        return action, dist

    episode = rollout(env, act, teacher, reset_seed, teacher_is_behaviour=True)
    observations = [{k: v[t] for k, v in episode["obs"].items()} for t in range(len(episode["actions"]) + 1)]
    actions = episode["actions"]
    releases = [t for t in range(1, len(actions)) if actions[t - 1][4] >= 0.5 > actions[t][4]
                and observations[t]["proprio"][5] > 0.5]
    return bool(episode["success"][-1]), (releases[0] - 1 if releases else None), observations, actions


def critic_credit(run_dir: Path, teacher: scripted.ScriptedTeacher, episodes: int, near_blue: float) -> dict:
    """Q(s, a + delta) - Q(s, a) of the run's critic at the carrying-near-blue states of
    teacher episodes, and at the last step before each release."""
    import jax.numpy as jnp

    from robotime.run.student import student_view
    from robotime.run.trained import load_trained

    run, learner, state = load_trained(run_dir)

    def q_of(obs: dict, actions: jnp.ndarray) -> jnp.ndarray:
        """The critic's expected Q of ``actions`` (the members' mean with an ensemble)."""
        return learner.q_values(state.critic_params, obs, actions)

    def view(obs: dict) -> dict:
        """What the student's networks see of batched ``obs``."""
        return student_view(obs, run.keys, run.normalizer, run.config.student_previous_action)

    def q_shifted(obs: dict, action: np.ndarray) -> np.ndarray:
        """Q of the action and of the action shifted by each delta toward blue's centre line."""
        direction = centre_direction(obs, obs["object_sizes"].reshape(3, 3)[BLUE])
        actions = np.repeat(action[None], 1 + len(DELTAS), 0)
        actions[1:, :2] = np.clip(actions[1:, :2] + np.array(DELTAS)[:, None] * direction, -1.0, 1.0)
        return np.asarray(q_of(view(batch_obs(obs)), jnp.asarray(actions[None])))[0]

    def q_moved(obs: dict, action: np.ndarray) -> np.ndarray:
        """Q of the action at the state and at the state moved as far as each delta would move it."""
        states = [obs] + [moved_toward_centre(obs, d * scripted.STEP_SCALE[0]) for d in DELTAS]
        batch = {k: np.stack([o[k] for o in states]) for k in obs}
        actions = np.repeat(action[None, None], len(states), 0)
        return np.asarray(q_of(view(batch), jnp.asarray(actions)))[:, 0]

    near_steps, last_steps, last_states, last_q = [], [], [], {True: [], False: []}
    for ep in range(episodes):
        success, last, observations, actions = teacher_episode(run.eval_env, teacher, eval_seed(run.config.seed, ep),
                                                               near_blue)
        near = [q_shifted(o, a) for o, a in zip(observations, actions) if carrying_near_blue(o, near_blue)]
        near_steps += [q[1:] - q[0] for q in near]
        if last is not None:
            q = q_shifted(observations[last], actions[last])
            last_steps.append(q[1:] - q[0])
            last_q[success].append(float(q[0]))
            moved = q_moved(observations[last], actions[last])
            last_states.append(moved[1:] - moved[0])

    def summary(diffs: list[np.ndarray]) -> dict:
        d = np.array(diffs)
        if not len(d):
            return {"states": 0}
        return {"states": len(d), **{f"delta {x}": {"mean": float(d[:, i].mean()), "median": float(np.median(d[:, i])),
                                                    "share_positive": float(np.mean(d[:, i] > 0))}
                                     for i, x in enumerate(DELTAS)}}

    return {"run": str(run_dir), "eta": run.config.eta, "near blue": summary(near_steps),
            "last step": summary(last_steps), "last step, state moved": summary(last_states),
            "last step Q": {"of episodes that succeed": float(np.mean(last_q[True])) if last_q[True] else None,
                            "of episodes that fail": float(np.mean(last_q[False])) if last_q[False] else None}}


def knob_costs(env, name: str, episodes: int, seed: int) -> dict[str, float]:
    """Measurement 1: the teacher's success with each imperfection removed in turn."""
    costs = {}
    for variant, knobs in knob_variants(scripted.TEACHERS[name]).items():
        teacher = scripted.ScriptedTeacher(name, knobs)
        costs[variant] = evaluate(env, lambda o: teacher(batch_obs(o)).mode()[0], episodes, seed=seed,
                                  show_progress=False).success
        print(f"teacher {variant:18s} success {100 * costs[variant]:5.1f} %", flush=True)
    return costs


def release_offsets(episodes: list, placement_error: float) -> dict:
    """Success by red's distance from blue's centre line when let go, and that distance's
    correlation with the part of it that blue's yaw alone decides (a box blue with unequal sides)."""
    offsets = np.array([centre_line_offset(obs[last + 1]) if last is not None else np.nan
                        for _, last, obs, _ in episodes])
    won = np.array([success for success, _, _, _ in episodes])
    table = {}
    for low, high in OFFSET_BINS:
        inside = (offsets >= low) & (offsets < high)
        share = float(won[inside].mean()) if inside.any() else None
        table[f"{100 * low:.1f}-{100 * high:.1f} cm"] = {"episodes": int(inside.sum()), "success": share}
        print(f"red let go {100 * low:.1f}-{100 * high:.1f} cm from blue's centre line: {int(inside.sum()):3d} "
              f"episodes, success {'-' if share is None else f'{100 * share:.0f} %'}", flush=True)
    out: dict = {"success_by_release_offset": table}
    blue_half = episodes[0][2][0]["object_sizes"].reshape(3, 3)[BLUE]
    if blue_half[0] != blue_half[1]:
        predicted = np.array([abs(placement_error * scripted.PLACEMENT_DIRECTION @ centre_direction(obs[last + 1],
                                                                                                   blue_half))
                              if last is not None else np.nan for _, last, obs, _ in episodes])
        known = ~np.isnan(offsets)
        out["offset_from_blue_yaw_correlation"] = corr = float(np.corrcoef(offsets[known], predicted[known])[0, 1])
        print(f"correlation of that distance with the one blue's yaw alone gives (the constant placement error "
              f"projected on blue's narrow axis): {corr:.2f}", flush=True)
    return out


def shift_gains(env, teacher: scripted.ScriptedTeacher, seeds: list[int], episodes: list, near: float) -> dict:
    """Measurement 2: success with the x-y command shifted toward blue's centre line."""
    gains = {}
    for delta in DELTAS:
        sustained = np.mean([teacher_episode(env, teacher, seed, near, delta)[0] for seed in seeds])
        last = np.mean([teacher_episode(env, teacher, seed, near, delta, shift_at=release)[0]
                        if release is not None else success for seed, (success, release, _, _) in zip(seeds, episodes)])
        gains[str(delta)] = {"sustained": float(sustained), "last step": float(last)}
        print(f"teacher shifted {delta:4.2f} toward blue's centre line: sustained near blue {100 * sustained:5.1f} %, "
              f"at the last step before the release {100 * last:5.1f} %", flush=True)
    return gains


def print_critic(critic: dict) -> None:
    for where in ("near blue", "last step", "last step, state moved"):
        for key, row in critic[where].items():
            if key.startswith("delta"):
                print(f"critic {where:22s} + {key[6:]}: Q difference mean {row['mean']:7.3f}, median "
                      f"{row['median']:7.3f}, positive at {100 * row['share_positive']:3.0f} % of "
                      f"{critic[where]['states']} states (eta {critic['eta']})", flush=True)
    q = {k: "-" if v is None else f"{v:.1f}" for k, v in critic["last step Q"].items()}
    print(f"critic Q at the last step before the release: {q['of episodes that succeed']} in the episodes that "
          f"succeed, {q['of episodes that fail']} in those that fail", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--triplet", default="2")
    parser.add_argument("--teacher", default="generalization")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--near", type=float, default=0.035, help="x-y distance (m) of red from blue counted as near")
    parser.add_argument("--run", type=Path, help="a finished run whose critic to probe")
    parser.add_argument("--name", help="results file name (default: teacher-triplet[-run])")
    parser.add_argument("--out", type=Path, help="results file (default research/results/placement_credit/<name>.json)")
    args = parser.parse_args()
    env = make_env("ministack", args.triplet)
    result: dict = {"triplet": args.triplet, "teacher": args.teacher, "episodes": args.episodes,
                    "teacher_version": scripted.ScriptedTeacher.VERSION,
                    "knobs": knob_costs(env, args.teacher, args.episodes, args.seed)}
    teacher = scripted.ScriptedTeacher(args.teacher)
    seeds = [eval_seed(args.seed, ep) for ep in range(args.episodes)]
    episodes = [teacher_episode(env, teacher, seed, args.near) for seed in seeds]
    result |= release_offsets(episodes, teacher.knobs.placement_error)
    result["shift"] = shift_gains(env, teacher, seeds, episodes, args.near)
    name = args.name or f"{args.teacher}-triplet{args.triplet}"
    if args.run:
        result["critic"] = critic_credit(args.run, teacher, min(args.episodes, 30), args.near)
        print_critic(result["critic"])
        name = args.name or f"{name}-{args.run.parent.name}-{args.run.name}"
    path = args.out or RESULTS / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
