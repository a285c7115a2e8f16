"""Does imitating only the teacher's successful episodes beat the teacher?

Copies the successful episodes among the first ``--episodes`` of a seed's cached teacher
dataset into a dataset cache of their own (the same store name, so a run finds it), with
the teacher evaluations cached beside the source, and trains ``--method`` there on all of
them (its budget is their number, ``offline_fraction`` 1). The run is an ordinary one: its
final evaluation is by the deployed controller on the seed's evaluation episodes, the
teacher's beside it.

    python research/diagnostics/success_filter.py --source-cache DIR --triplet 2 --seed 0 \
        --episodes 300 --out RUN
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from robotime.config import RunConfig
from robotime.data.episodes import EpisodeStore, episode_success
from robotime.run.datasets import dataset_name
from robotime.run.loop import train

SETTINGS: dict = {}  # settings of the run over those above and RunConfig's defaults (none: as robotime trains)


def filtered_cache(source_cache: Path, config: RunConfig, episodes: int, cache: Path) -> int:
    """Write the successful episodes among the first ``episodes`` of the source store into
    ``cache`` (once), with the source's teacher evaluations; the number kept."""
    name = dataset_name(config)
    source = EpisodeStore(source_cache / name)
    target_dir = cache / name
    if not target_dir.exists():
        target = EpisodeStore(target_dir, source.spec)
        for slot in source.indices()[:episodes]:
            episode, meta = source.load(slot)
            if episode_success(episode):
                target.append(episode, meta)
        for evaluation in source_cache.glob("teacher-eval-*.json"):
            shutil.copy(evaluation, cache / evaluation.name)
    return len(EpisodeStore(target_dir))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source-cache", type=Path, required=True)
    parser.add_argument("--triplet", default="2")
    parser.add_argument("--teacher", default="generalist")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=300, help="teacher episodes the successes are taken from")
    parser.add_argument("--method", default="bc")
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    cache = args.out.parent / f"{args.out.name}-datasets"
    probe = RunConfig(task="ministack", triplet=args.triplet, teacher=args.teacher, seed=args.seed)
    kept = filtered_cache(args.source_cache, probe, args.episodes, cache)
    print(f"{kept} of the first {args.episodes} teacher episodes succeed")
    config = RunConfig(**{"task": "ministack", "triplet": args.triplet, "teacher": args.teacher, "seed": args.seed,
                          "method": args.method, "budget": kept, "offline_fraction": 1.0,
                          "eval_episodes": args.eval_episodes, "dataset_cache": str(cache), **SETTINGS})
    result = train(config, out=str(args.out))
    print(json.dumps({k: result[k] for k in ("final_success", "teacher_success", "final_sampled_success",
                                             "final_mode_success")}))


if __name__ == "__main__":
    main()
