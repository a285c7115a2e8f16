"""RGB-stacking teachers per test triplet, next to the published rates.

Each teacher acts with its deterministic (mode) action on its triplet's evaluation
seeds, split over ``--workers`` processes (one environment and teacher each). Episode
success is the released benchmark's: sparse reward 1 at the final step; success at any
step is reported too. The mastery teacher is DeepMind's released specialist of the
triplet (published: 77.7 / 47.4 / 83.5 / 79.9 / 89.5 %); the paper's generalization
teacher reached 36.5 / 41.1 / 44.7 / 81.5 / 90.4 %. Every episode's outcome is stored,
so a run that is stopped resumes where it was.

    python benchmarks/rgb_teacher_fidelity.py --teacher mastery --episodes 100 --workers 2
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one BLAS thread per worker process

PUBLISHED = {"mastery": {"1": 0.777, "2": 0.474, "3": 0.835, "4": 0.799, "5": 0.895},
             "generalization": {"1": 0.365, "2": 0.411, "3": 0.447, "4": 0.815, "5": 0.904}}
PUBLISHED_SOURCE = {"mastery": "released specialists (rgb_stacking README, 1000 episodes x 2 seeds)",
                    "generalization": "the paper's generalization teacher (table 2)"}

_worker: dict = {}


def _init(teacher: str, triplet: str, floor_check: str) -> None:
    from robotime.tasks.rgb_stacking.env import RGBStackingEnv
    from robotime.teachers.registry import make_teacher
    from robotime.teachers.rgb_stacking_specialists import SpecialistTeacher

    _worker["env"] = RGBStackingEnv(triplet=triplet, obs_mode="state", floor_check=floor_check)
    if teacher.startswith("specialist-"):  # one triplet's specialist applied to another triplet
        _worker["teacher"] = SpecialistTeacher(teacher.removeprefix("specialist-"))
    else:
        _worker["teacher"] = make_teacher("rgb-stacking", teacher, triplet)


def _episode(reset_seed: int) -> tuple[int, bool, bool]:
    from robotime.run.evaluate import episode_outcome
    from robotime.teachers.base import batch_obs

    teacher = _worker["teacher"]
    final, hit = episode_outcome(_worker["env"], lambda o: teacher(batch_obs(o)).mode()[0], reset_seed)
    return reset_seed, final, hit


def run_triplet(teacher: str, triplet: str, episodes: int, seed: int, workers: int, floor_check: str,
                store: Path) -> dict:
    """Outcomes of ``episodes`` episodes (resuming from ``store``) and their summary."""
    from robotime.run.evaluate import eval_seed, summarise_outcomes

    done = json.loads(store.read_text()) if store.exists() else {}
    todo = [eval_seed(seed, ep) for ep in range(episodes) if str(eval_seed(seed, ep)) not in done]
    if todo:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init,
                                 initargs=(teacher, triplet, floor_check)) as pool:
            for i, (reset_seed, final, hit) in enumerate(pool.map(_episode, todo), 1):
                done[str(reset_seed)] = [final, hit]
                store.write_text(json.dumps(done))
                finals = [f for f, _ in done.values()]
                print(f"\r  triplet {triplet}: {len(done)}/{episodes} episodes, success {100 * sum(finals) / len(finals):.1f} %",
                      end="", flush=True)
        print()
    outcomes = [tuple(done[str(eval_seed(seed, ep))]) for ep in range(episodes)]
    r = summarise_outcomes(outcomes)
    return {**r.as_dict(), "published": PUBLISHED.get(teacher, PUBLISHED["mastery"])[triplet]}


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
        store = out / f"{args.teacher}-{args.floor_check}-t{t}-s{args.seed}.episodes.json"
        per_triplet[t] = run_triplet(args.teacher, t, args.episodes, args.seed, args.workers, args.floor_check, store)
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
