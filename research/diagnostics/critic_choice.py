"""Can a trained run's critic choose between its student's and its teacher's actions?

IBRL's deployment rule (Hu et al. 2023): at each step the critic values the actor's action
and an imitation policy's, and the higher-valued one is taken. robotime's teacher is such a
proposer. This replays a finished run's evaluation episodes (the same reset seeds) with

- ``choice``: the student's and the teacher's deployed (switch-rule) actions as candidates
  (what a run with ``teacher_proposals`` reports as ``final_proposals_success``);
- ``choice+samples``: those two plus K samples of each policy's distribution;

and prints, per run, the success of each beside the student's and the teacher's own deployed
controllers, and how often the teacher's candidate was taken.

    python research/diagnostics/critic_choice.py RUN_DIR [RUN_DIR ...] [--episodes 100] [--samples 8]
"""

from __future__ import annotations

import argparse
import json

import jax
import numpy as np

from robotime.distributions import ActionDistribution
from robotime.gripper import DeterministicController
from robotime.run.evaluate import eval_seed, episode_outcome
from robotime.run.student import student_view
from robotime.run.trained import load_trained
from standstill import trained_teacher  # beside this script
from robotime.spaces import batch_obs


class CriticChoice:
    """The highest-valued candidate at each step: the student's and the teacher's deployed
    actions, and ``samples`` draws of each one's distribution."""

    def __init__(self, run, learner, state, samples: int, seed: int) -> None:
        self.run, self.learner, self.state, self.samples = run, learner, state, samples
        self.rng = np.random.default_rng(seed)
        self.student = DeterministicController(self._student_dist, "switch")
        self.teacher = DeterministicController(run.teacher, "switch")
        self.steps = self.teacher_taken = 0

    def _view(self, obs):
        return student_view(obs, self.run.keys, self.run.normalizer, self.run.config.student_previous_action)

    def _student_dist(self, obs) -> ActionDistribution:
        return ActionDistribution.from_params(jax.device_get(self.learner.distribution(self.state.actor_params,
                                                                                        self._view(obs))))

    def reset(self) -> None:
        self.student.reset()
        self.teacher.reset()

    def __call__(self, obs) -> np.ndarray:
        candidates, owners = [self.student(obs), self.teacher(obs)], [0, 1]
        batched = batch_obs(obs)
        for owner, dist in ((0, self._student_dist(batched)), (1, self.run.teacher(batched))):
            candidates += [dist.sample(self.rng)[0] for _ in range(self.samples)]
            owners += [owner] * self.samples
        actions = np.stack(candidates).astype(np.float32)[None]
        q = np.asarray(self.learner.q_values(self.state.critic_params, self._view(batched), actions))[0]
        best = int(np.argmax(q))
        self.steps += 1
        self.teacher_taken += owners[best]
        return actions[0, best]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--samples", type=int, default=8)
    args = p.parse_args()
    for out in args.runs:
        run, learner, state = load_trained(out, trained_teacher(out))
        stored = json.loads((run.out / "result.json").read_text())
        row = {"run": str(out), "student_switch": stored.get("final_switch_success"),
               "teacher_switch": stored.get("teacher_switch_success")}
        for name, samples in (("choice", 0), ("choice+samples", args.samples)):
            policy = CriticChoice(run, learner, state, samples, run.config.seed)
            outcomes = [episode_outcome(run.env, policy, eval_seed(run.config.seed, ep)) for ep in range(args.episodes)]
            row[name] = float(np.mean([final for final, _ in outcomes]))
            row[name + "_any_step"] = float(np.mean([hit for _, hit in outcomes]))
            row[name + "_teacher_taken"] = policy.teacher_taken / max(policy.steps, 1)
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
