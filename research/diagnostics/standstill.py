"""Why a ministack student's mode policy fails: standstills, and the teacher labels behind them.

Loads a finished ministack run (config, normaliser, last checkpoint), rolls out its mode
policy on the run's evaluation seeds and calls an episode a *standstill* when it fails
and, over its last ``--window`` steps, every arm component of the mode action stays
below ``--still`` in magnitude with the gripper command unchanged: the student stopped
where its mean action is zero. For each standstill it records what the teacher would
do at the final state, where the pinch is relative to red, and whether the gripper is
the one waiting: the student's mode keeps it open (closing probability below one half)
where the teacher would close it.

It then reads the run's training data (teacher episodes of the dataset cache, student
episodes in ``online/``) and, at every stored state where the pinch hovers over red
(within ``--xy`` in x-y, 2.5-4 cm above red's centre, gripper open), takes the
teacher's stored vertical command. A teacher whose commands there split between
"descend" and "rise" (it rises to re-align the grasp yaw, which the student must infer
from the objects' poses) gives labels that a regression averages to zero: the standstill.
The split is given for the teacher's and the student's episodes apart as well: the
student's own episodes bring the states where it hovers, relabelled by the teacher.
The same split is taken lower down, at the *descent* states: over red, open, with the
pinch between the height at which the teacher closes and red's top, which is where most
arm standstills end. There it also gives the share of the "rise" labels at which the
teacher's grasp yaw is more than 0.15 rad off (where its approach starts to rise), and
the mean vertical command of the teacher and of the trained student where the grasp yaw
is aligned and where it is off.

Every failed episode's end is also put in one class (``failure_ends``), from the final
state, the student's mode action there and the teacher's:
  waits_to_close    the gripper is open where the teacher would close it and the student
                    keeps it open (its closing probability is below one half): at the
                    grasp depth over red, the arm stopped at the floor
  waits_to_release  the student holds red (grasp flag set) where the teacher would let go
  stacked_then_lost neither, and red rested on blue at some earlier step (it fell off)
  arm_standstill    none of these, and the arm has been still over the last ``--window`` steps
                    (for these, the pinch's height above red's centre, the teacher's
                    grasp-yaw error at the final state and, for a method with a critic,
                    Q(s, student's action) and Q(s, teacher's action) - Q(s, student's
                    action) there are kept: the critic's case for moving on, against the
                    run's temperature eta. The critic learns the values of the sampled
                    policy, which moves on by itself, so one step of waiting costs it
                    only about (1 - discount) Q)
  other             the rest (a grasp that went wrong, time run out on the way)
The teacher switches its gripper where its arm reaches its target, so a student whose
gripper probability there is not yet past one half stays at that target for good.

Prints the counts and writes ``<run>/standstill.json``.

    python research/diagnostics/standstill.py "research/results/dagger_standstill/dagger/budget=300/s0" [--episodes 100]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from functools import partial
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import jax
import numpy as np

from robotime.config import RunConfig
from robotime.data.episodes import EpisodeStore
from robotime.distributions import ARM_DIMS, ActionDistribution, gripper_probs, mode
from robotime.run.actors import rollout
from robotime.run.evaluate import eval_seed
from robotime.run.student import student_view
from robotime.run.trained import load_trained
from robotime.spaces import batch_obs
from robotime.teachers import scripted
from robotime.teachers.base import Teacher

PINCH, GAP, FLAG = slice(0, 3), 4, 5  # proprio layout (robotime/tasks/ministack/env.py)
RED = slice(0, 3)  # objects: red's position first
END_CLASSES = ("waits_to_close", "waits_to_release", "stacked_then_lost", "arm_standstill", "other")
TEACHER_COMMANDS = ("x-y", "descend", "rise", "turn")  # the largest arm component of a teacher command
CLOSE_HEIGHT = 0.012  # above red's bottom: the scripted teacher closes below this (grasp depth + 6 mm)
YAW_OFF = 0.15  # rad: the scripted teacher's approach starts to rise at this grasp-yaw error


def _open_over_red(proprio: np.ndarray, objects: np.ndarray, xy: float) -> tuple[np.ndarray, np.ndarray]:
    """The pinch's offset from red's centre, and where it is within ``xy`` of red in x-y with the fingers open."""
    rel = proprio[:, PINCH] - objects[:, RED]
    return rel, (np.abs(rel[:, 0]) < xy) & (np.abs(rel[:, 1]) < xy) & (proprio[:, GAP] > 0.05)


def hover_mask(proprio: np.ndarray, objects: np.ndarray, xy: float) -> np.ndarray:
    """States with the pinch over red: within ``xy`` in x-y, 2.5-4 cm above its centre, gripper open."""
    rel, over = _open_over_red(proprio, objects, xy)
    return over & (rel[:, 2] > 0.025) & (rel[:, 2] < 0.04)


def descent_mask(proprio: np.ndarray, objects: np.ndarray, sizes: np.ndarray, xy: float) -> np.ndarray:
    """States with the pinch over red within ``xy``, between the teacher's close height and red's top, open."""
    rel, over = _open_over_red(proprio, objects, xy)
    red_half = sizes[:, 2]
    return over & (rel[:, 2] > CLOSE_HEIGHT - red_half) & (rel[:, 2] < red_half)


def largest_command(action: np.ndarray) -> str:
    """Which of ``TEACHER_COMMANDS`` the largest arm component of an action is."""
    i = int(np.argmax(np.abs(action[:ARM_DIMS])))
    if i == 2:
        return "descend" if action[2] < 0 else "rise"
    return "turn" if i == 3 else "x-y"


def _vertical_split(z: np.ndarray) -> dict:
    """How many teacher vertical commands there are, and the fractions that descend and rise."""
    return {"states": int(z.size), "descends": float(np.mean(z < -0.5)) if z.size else None,
            "rises": float(np.mean(z > 0.5)) if z.size else None}


def _descent_split(z: np.ndarray, yaw_error: np.ndarray, student_z: np.ndarray) -> dict:
    """``_vertical_split``, the share of the rises at which the grasp yaw is over ``YAW_OFF`` off,
    and the mean vertical command of the teacher and of the trained student where it is and is not."""
    rises, off = z > 0.5, yaw_error > YAW_OFF

    def mean(x: np.ndarray) -> float | None:
        return float(np.mean(x)) if x.size else None

    return {**_vertical_split(z), "rises_yaw_off": mean(off[rises]),
            "teacher_z_aligned": mean(z[~off]), "student_z_aligned": mean(student_z[~off]),
            "teacher_z_yaw_off": mean(z[off]), "student_z_yaw_off": mean(student_z[off])}


def _z_means(split: dict, where: str) -> str:
    """"teacher / student" mean vertical commands of a descent split, ``where`` "aligned" or "yaw_off"."""
    values = (split[f"{who}_z_{where}"] for who in ("teacher", "student"))
    return " / ".join("-" if v is None else f"{v:+.2f}" for v in values)


def end_class(student_action: np.ndarray, teacher_action: np.ndarray, proprio: np.ndarray, stacked: bool,
              still: bool) -> str:
    """The class of a failed episode's end (module docstring) from its final state
    (``stacked``: red rested on blue at some step)."""
    if teacher_action[ARM_DIMS] == 1.0 and student_action[ARM_DIMS] == 0.0 and proprio[GAP] > 0.05:
        return "waits_to_close"
    if teacher_action[ARM_DIMS] == 0.0 and student_action[ARM_DIMS] == 1.0 and proprio[FLAG] > 0.5:
        return "waits_to_release"
    if stacked:
        return "stacked_then_lost"
    return "arm_standstill" if still else "other"


def trained_teacher(run_dir: Path) -> Teacher | None:
    """The scripted variant a run was trained from, when ``teacher_variant.py`` made it (its
    ``teacher_variant.json`` names the teacher and the changed knobs); None for a run whose
    config names its teacher."""
    path = Path(run_dir) / "teacher_variant.json"
    if not path.exists():
        return None
    variant = json.loads(path.read_text())
    base = scripted.TEACHERS[variant["teacher"]]
    return scripted.ScriptedTeacher(variant["teacher"], dataclasses.replace(base, **variant["knobs"]))


def diagnose(run_dir: Path, teacher: Teacher | None = None, episodes: int = 100, window: int = 20,
             still: float = 0.05, xy: float = 0.006) -> dict:
    """The counts of the module docstring for a finished ministack run (``teacher``: the
    one it was trained from, when that was not the named teacher of its config)."""
    config = RunConfig.load(run_dir / "config.json")
    if config.task != "ministack" or config.obs_mode != "state":
        raise SystemExit(f"{run_dir} is a {config.task}/{config.obs_mode} run; this diagnosis reads ministack's "
                         "state layout")
    run, learner, state = load_trained(run_dir, teacher or trained_teacher(run_dir))
    apply = jax.jit(learner.actor.apply)
    q_of = partial(learner.q_values, state.critic_params) if learner.method.needs_critic else None
    env, teacher = run.eval_env, run.teacher

    def view(obs: dict) -> dict[str, np.ndarray]:
        """What the student's networks see of batched ``obs``."""
        return student_view(obs, run.keys, run.normalizer, config.student_previous_action)

    def students(obs: dict) -> dict[str, np.ndarray]:
        """The trained student's distribution at a batch of observations."""
        return jax.device_get(apply(state.actor_params, view(obs)))

    def student(obs: dict) -> dict[str, np.ndarray]:
        return students(batch_obs(obs))

    def act(obs: dict) -> tuple[np.ndarray, ActionDistribution]:
        params = student(obs)
        return mode(params)[0], ActionDistribution.from_params(params)

    failures, standstills, over_red, gripper_waits = 0, 0, 0, 0
    still_heights: list[float] = []
    still_yaw_errors: list[float] = []
    still_q: list[float] = []
    still_q_gains: list[float] = []
    teacher_commands = dict.fromkeys(TEACHER_COMMANDS, 0)
    close_probs: list[float] = []
    ends = dict.fromkeys(END_CLASSES, 0)
    for episode in range(episodes):
        ep = rollout(env, act, teacher, eval_seed(config.seed, episode))
        if ep["success"][-1]:
            continue
        failures += 1
        obs = {k: v[-1] for k, v in ep["obs"].items()}
        tail = ep["actions"][-window:]
        is_still = bool(np.all(np.abs(tail[:, :ARM_DIMS]) < still) and np.all(tail[:, ARM_DIMS] == tail[0, ARM_DIMS]))
        teacher_action, final = teacher(batch_obs(obs)).mode()[0], student(obs)
        student_action = mode(final)[0]
        rel = obs["proprio"][PINCH] - obs["objects"][RED]
        end = end_class(student_action, teacher_action, obs["proprio"], bool(ep["success"].any()), is_still)
        ends[end] += 1
        if end == "arm_standstill":
            still_heights.append(float(rel[2]))
            still_yaw_errors.append(float(teacher.grasp_yaw_error(batch_obs(obs))[0]))
            if q_of is not None:
                q = q_of(view(batch_obs(obs)), np.stack([teacher_action, student_action])[None])
                still_q.append(float(q[0, 1]))
                still_q_gains.append(float(q[0, 0] - q[0, 1]))
        if is_still:
            standstills += 1
            if np.max(np.abs(teacher_action[:ARM_DIMS])) > 0.5:
                teacher_commands[largest_command(teacher_action)] += 1
            over_red += int(np.linalg.norm(rel[:2]) < 0.01)
            if teacher_action[ARM_DIMS] == 1.0 and tail[-1, ARM_DIMS] == 0.0:  # the teacher would close
                gripper_waits += 1
                close_probs.append(float(gripper_probs(final)[0, 1]))

    stores = {"student": EpisodeStore(run.out / "online")}
    offline_dir = run.teacher_data_dir()
    if config.n_offline and offline_dir.exists():
        stores["teacher"] = EpisodeStore(offline_dir)
    labels, descent = {}, {}
    for source, store in stores.items():
        labels[source], down, yaw_errors, student_down = [np.zeros(0)], [np.zeros(0)], [np.zeros(0)], [np.zeros(0)]
        for ep, _ in store.episodes():
            states = {k: v[:-1] for k, v in ep["obs"].items()}
            mask = hover_mask(states["proprio"], states["objects"], xy)
            labels[source].append(ep["teacher"]["mean"][mask, 2])
            mask = descent_mask(states["proprio"], states["objects"], states["object_sizes"], xy)
            if mask.any():
                down.append(ep["teacher"]["mean"][mask, 2])
                there = {k: v[mask] for k, v in states.items()}
                yaw_errors.append(teacher.grasp_yaw_error(there))
                student_down.append(students(there)["mean"][:, 2])
        descent[source] = _descent_split(*(np.concatenate(x) for x in (down, yaw_errors, student_down)))
    hover = {source: _vertical_split(np.concatenate(z)) for source, z in labels.items()}
    both = _vertical_split(np.concatenate([np.concatenate(z) for z in labels.values()]))
    return {
        "run": str(run_dir), "episodes": episodes, "failures": failures, "failure_ends": ends,
        "standstills": standstills, "standstills_teacher_would_move": sum(teacher_commands.values()),
        "standstills_over_red": over_red, "standstills_teacher_command": teacher_commands,
        "standstills_gripper_waits": gripper_waits,
        "gripper_waits_close_probs": close_probs, "hover_states": both["states"],
        "hover_teacher_descends": both["descends"], "hover_teacher_rises": both["rises"],
        "hover_by_episodes": hover, "arm_still_heights": still_heights, "arm_still_yaw_errors": still_yaw_errors,
        "arm_still_q": still_q if q_of is not None else None,
        "arm_still_q_gains": still_q_gains if q_of is not None else None,
        "eta": config.eta, "discount": config.discount, "descent_by_episodes": descent,
    }


def report(result: dict) -> None:
    ends = ", ".join(f"{k} {v}" for k, v in result["failure_ends"].items())
    print(f"{result['run']}: {result['failures']}/{result['episodes']} evaluation episodes failed; they end: {ends}. "
          f"{result['standstills']} end in a standstill ({result['standstills_over_red']} with the pinch within 1 cm "
          f"of red in x-y); at {result['standstills_teacher_would_move']} of those final states the teacher would "
          f"move (some |arm command| > 0.5; its largest: "
          f"{', '.join(f'{k} {v}' for k, v in result['standstills_teacher_command'].items())}); "
          f"in {result['standstills_gripper_waits']} the student holds the gripper "
          f"open where the teacher would close it (closing probabilities "
          f"{np.round(result['gripper_waits_close_probs'], 2).tolist()})")
    heights, yaw_errors = np.array(result["arm_still_heights"]), np.array(result["arm_still_yaw_errors"])
    if heights.size:
        print(f"arm-still ends: pinch above red's centre {np.round(100 * np.sort(heights), 1).tolist()} cm; "
              f"grasp yaw under {YAW_OFF} rad off in {int(np.sum(yaw_errors < YAW_OFF))} of {heights.size}")
        if result["arm_still_q_gains"] is not None:
            q = np.array(result["arm_still_q"])
            print(f"  the critic's Q(student's action) there: median {np.median(q):.1f} (one step's wait costs "
                  f"about {(1 - result['discount']) * np.median(q):.2f}); Q(teacher's action) - Q(student's): "
                  f"{np.round(np.sort(result['arm_still_q_gains']), 2).tolist()} (eta {result['eta']})")
    for source, split in result["descent_by_episodes"].items():
        if split["states"]:
            rises_off = "" if split["rises_yaw_off"] is None else \
                f" ({100 * split['rises_yaw_off']:.0f} % of the rises with the grasp yaw over {YAW_OFF} rad off)"
            print(f"teacher's vertical command at the descent states over red of the {source} episodes: "
                  f"{split['states']} states, descend {100 * split['descends']:.0f} %, "
                  f"rise {100 * split['rises']:.0f} %{rises_off}")
            print(f"  mean vertical command there, teacher / trained student: grasp yaw aligned "
                  f"{_z_means(split, 'aligned')}, over {YAW_OFF} rad off {_z_means(split, 'yaw_off')}")
    if result["hover_states"]:
        print(f"teacher's vertical command at {result['hover_states']} stored hover states over red: descend "
              f"(< -0.5) {100 * result['hover_teacher_descends']:.0f} %, rise (> 0.5) "
              f"{100 * result['hover_teacher_rises']:.0f} %")
        for source, split in result["hover_by_episodes"].items():
            if split["states"]:
                print(f"  in the {source} episodes: {split['states']} states, descend {100 * split['descends']:.0f} %, "
                      f"rise {100 * split['rises']:.0f} %")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--window", type=int, default=20, help="final steps that must be still")
    parser.add_argument("--still", type=float, default=0.05, help="largest |arm command| of a still step")
    parser.add_argument("--xy", type=float, default=0.006, help="x-y radius (m) of a hover state over red")
    args = parser.parse_args()
    result = diagnose(args.run, None, args.episodes, args.window, args.still, args.xy)
    report(result)
    (args.run / "standstill.json").write_text(json.dumps(result, indent=2))
    print(f"wrote {args.run / 'standstill.json'}")


if __name__ == "__main__":
    main()
