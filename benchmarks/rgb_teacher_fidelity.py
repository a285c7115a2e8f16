"""RGB-stacking teachers per test triplet, next to the published rates.

Each teacher acts with its deterministic (mode) action on its triplet's evaluation
seeds, split over ``--workers`` processes (one environment and teacher each). Episode
success is the released benchmark's: sparse reward 1 at the final step; success at any
step is reported too. The mastery teacher is DeepMind's released specialist of the
triplet (published: 77.7 / 47.4 / 83.5 / 79.9 / 89.5 %); the paper's generalization
teacher reached 36.5 / 41.1 / 44.7 / 81.5 / 90.4 %; robotime's is triplet 5's specialist
on every triplet. Every episode's outcome is stored per policy, triplet and seed, so a
stopped run resumes where it was and teachers that are the same policy on a triplet
share their episodes.

    python benchmarks/rgb_teacher_fidelity.py --teacher mastery --episodes 100 --workers 2
"""

from __future__ import annotations

import argparse
import json
import os
from functools import partial
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one BLAS thread per worker process

PUBLISHED = {"mastery": {"1": 0.777, "2": 0.474, "3": 0.835, "4": 0.799, "5": 0.895},
             "generalization": {"1": 0.365, "2": 0.411, "3": 0.447, "4": 0.815, "5": 0.904}}
PUBLISHED_SOURCE = {"mastery": "released specialists (rgb_stacking README, 1000 episodes x 2 seeds)",
                    "generalization": "the paper's generalization teacher (table 2)"}

def policy_id(teacher: str, triplet: str) -> str:
    """The released policy a teacher name stands for on a triplet (``specialist-K``): runs
    of the same policy on the same seeds share their stored outcomes."""
    from robotime.teachers.registry import RGB_GENERALIZATION_SPECIALIST

    if teacher.startswith("specialist-"):
        return teacher
    if teacher == "mastery":
        return f"specialist-{triplet}"
    if teacher == "generalization":
        return f"specialist-{RGB_GENERALIZATION_SPECIALIST}"
    raise ValueError(f"unknown teacher {teacher!r}; choose mastery, generalization or specialist-K")


def specialist_policy(policy: str, triplet: str, floor_check: str):
    """A state environment of the triplet and the specialist's mode action on it."""
    from robotime.tasks.rgb_stacking.env import RGBStackingEnv
    from robotime.spaces import batch_obs
    from robotime.teachers.rgb_stacking_specialists import SpecialistTeacher

    teacher = SpecialistTeacher(policy.removeprefix("specialist-"))
    env = RGBStackingEnv(triplet=triplet, obs_mode="state", floor_check=floor_check)
    return env, lambda o: teacher(batch_obs(o)).mode()[0]


def run_triplet(teacher: str, triplet: str, episodes: int, seed: int, workers: int, floor_check: str,
                out: Path) -> dict:
    """Outcomes of ``episodes`` episodes (resuming from the stored ones in ``out``) and their summary."""
    from robotime.run.evaluate import eval_seed, outcomes_in_parallel, summarise_outcomes

    policy = policy_id(teacher, triplet)
    store = out / f"{policy}-{floor_check}-t{triplet}-s{seed}.episodes.json"
    done = json.loads(store.read_text()) if store.exists() else {}
    todo = [eval_seed(seed, ep) for ep in range(episodes) if str(eval_seed(seed, ep)) not in done]
    if todo:
        factory = partial(specialist_policy, policy, triplet, floor_check)
        for reset_seed, final, hit in outcomes_in_parallel(factory, todo, workers):
            done[str(reset_seed)] = [final, hit]
            store.write_text(json.dumps(done))
            finals = [f for f, _ in done.values()]
            print(f"\r  triplet {triplet}: {len(done)}/{episodes} episodes, success {100 * sum(finals) / len(finals):.1f} %",
                  end="", flush=True)
        print()
    outcomes = [tuple(done[str(eval_seed(seed, ep))]) for ep in range(episodes)]
    r = summarise_outcomes(outcomes)
    return {**r.as_dict(), "policy": policy, "published": PUBLISHED.get(teacher, PUBLISHED["mastery"])[triplet]}


def table(teacher: str, per_triplet: dict) -> str:
    rows = [f"{'triplet':>7s} {'success':>8s} {'95% CI':>13s} {'any step':>9s} {'published':>9s} {'inside CI':>9s} "
            f"{'episodes':>8s}"]
    for t, r in per_triplet.items():
        lo, hi = r["ci95"]
        inside = "yes" if lo <= r["published"] <= hi else "NO"
        rows.append(f"{t:>7s} {100 * r['success']:7.1f}% {100 * lo:5.1f}-{100 * hi:5.1f}% {100 * r['any_step_success']:8.1f}% "
                    f"{100 * r['published']:8.1f}% {inside:>9s} {r['episodes']:8d}")
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--teacher", default="mastery",
                        help="mastery, generalization, or specialist-K (triplet K's specialist on every --triplets)")
    parser.add_argument("--triplets", nargs="+", default=["1", "2", "3", "4", "5"])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--floor-check", default="released", choices=["released", "basket"],
                        help="released: red on the basket floor does not cancel success, as in the released env")
    parser.add_argument("--out", default="benchmarks/results/rgb_teachers")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    per_triplet = {}
    for t in args.triplets:
        per_triplet[t] = run_triplet(args.teacher, t, args.episodes, args.seed, args.workers, args.floor_check, out)
    text = table(args.teacher, per_triplet)
    print(f"{args.teacher} teacher on RGB-stacking (floor check: {args.floor_check}); "
          f"published: {PUBLISHED_SOURCE.get(args.teacher, PUBLISHED_SOURCE['mastery'])}")
    print(text)
    name = f"{args.teacher}-{args.floor_check}"
    (out / f"{name}.txt").write_text(text + "\n")
    (out / f"{name}.json").write_text(json.dumps({"args": vars(args), "per_triplet": per_triplet}, indent=2))
    print(f"wrote {out / (name + '.txt')} and {out / (name + '.json')}")


if __name__ == "__main__":
    main()
