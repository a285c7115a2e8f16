"""Does a run's critic know when its argmax gripper should change? Two measurements on a
finished ministack run with a critic, on its evaluation seeds:

1. **Failed episodes' ends.** Rolls out the deterministic policy (the arm at its mode, the
   gripper by the argmax) and, at the final state of each failed episode, takes the
   student's and the teacher's probability of changing the gripper command and the critic's
   preference for changing it, dQ = Q(s, mode arm, other command) - Q(s, mode arm, command).
   An end is *waiting* when the command has not changed over the last 20 steps. The same dQ is
   summarised over the steps of the successful episodes at which the policy keeps its command
   (where changing it was not needed).
2. **The critic's gripper at deployment.** The same rollouts with the gripper command that
   maximises log pi(g | s) + Q(s, mode arm, g) / eta_g, for each ``--eta-g`` (0: the argmax
   alone): a one-step improvement of the gripper alone, at the temperature eta_g. If the
   critic's dQ were reliable, a small eta_g would release and close where the argmax waits.

Prints both and writes ``<out>`` (JSON).

    python research/diagnostics/gripper_critic.py RUN --episodes 100 --eta-g 0 1 0.5 0.25 0.1 --out FILE
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import jax
import jax.numpy as jnp
import numpy as np

from robotime.distributions import ActionDistribution, gripper_probs, mode
from robotime.run.actors import rollout
from robotime.run.evaluate import episode_outcome, eval_seed
from robotime.run.student import student_view
from robotime.run.trained import load_trained
from standstill import trained_teacher  # beside this script

WAIT_STEPS = 20


def _quantiles(x: list[float]) -> list[float]:
    return np.round(np.quantile(x, [0.1, 0.25, 0.5, 0.75, 0.9]), 3).tolist() if len(x) else []


def measure(run_dir: Path, episodes: int, etas: list[float]) -> dict:
    run, learner, state = load_trained(run_dir, trained_teacher(run_dir))
    if not learner.method.needs_critic:
        raise SystemExit(f"{run_dir} is a {learner.method.name} run, which has no critic")

    @jax.jit
    def scores(obs: dict) -> tuple:
        """The policy's parameters, and Q at the mode arm with each gripper command (B, 2)."""
        p = learner.actor.apply(state.actor_params, obs)
        arm = jnp.clip(p["mean"], -1.0, 1.0)
        actions = jnp.stack([jnp.concatenate([arm, jnp.full(arm.shape[:-1] + (1,), g, arm.dtype)], -1)
                             for g in (0.0, 1.0)], 1)
        return p, learner.q_values(state.critic_params, obs, actions)

    def view(obs: dict) -> dict:
        """What the student's networks see of batched ``obs``."""
        return student_view(obs, run.keys, run.normalizer, run.config.student_previous_action)

    def student(obs: dict) -> tuple:
        return jax.device_get(scores(view({k: v[None] for k, v in obs.items()})))

    def act(obs: dict) -> tuple[np.ndarray, ActionDistribution]:
        params, _ = student(obs)
        return mode(params)[0].astype(np.float32), ActionDistribution.from_params(params)

    ends, keep_dq = [], []
    for e in range(episodes):
        ep = rollout(run.eval_env, act, run.teacher, eval_seed(run.config.seed, e))
        _, q = jax.device_get(scores(view({k: v[:-1] for k, v in ep["obs"].items()})))
        command = ep["actions"][:, ep["behaviour"]["mean"].shape[-1]].astype(int)  # after the arm's entries
        dq = q[np.arange(len(command)), 1 - command] - q[np.arange(len(command)), command]
        p_change = np.abs(command - gripper_probs(ep["behaviour"])[:, 1])
        teacher_change = np.abs(command - gripper_probs(ep["teacher"])[:, 1])
        if ep["success"][-1]:
            kept = np.ones(len(command), bool)
            kept[np.flatnonzero(np.diff(command))] = False  # the step before a change
            keep_dq += dq[kept].tolist()
        else:
            ends.append({"episode": e, "closed": bool(command[-1]),
                         "waiting": bool(np.all(command[-WAIT_STEPS:] == command[-1])),
                         "p_change": float(p_change[-1]), "teacher_p_change": float(teacher_change[-1]),
                         "dq": float(dq[-1]), "q": float(q[-1, command[-1]])})
    waiting = [x for x in ends if x["waiting"]]
    summary = {"failures": len(ends), "waiting": len(waiting),
               "waiting_closed": sum(x["closed"] for x in waiting),
               "waiting_dq": _quantiles([x["dq"] for x in waiting]),
               "waiting_share_dq_positive": float(np.mean([x["dq"] > 0 for x in waiting])) if waiting else None,
               "waiting_p_change": _quantiles([x["p_change"] for x in waiting]),
               "waiting_teacher_p_change": _quantiles([x["teacher_p_change"] for x in waiting]),
               "kept_steps": len(keep_dq), "kept_dq": _quantiles(keep_dq),
               "kept_share_dq_positive": float(np.mean(np.array(keep_dq) > 0)) if keep_dq else None}

    def critic_gripper(eta: float):
        """The mode arm with the gripper command maximising log pi(g | s) + Q(s, arm, g) / eta."""
        def act(obs: dict) -> np.ndarray:
            params, q = student(obs)
            logp = np.asarray(jax.nn.log_softmax(params["gripper_logits"][0]))
            g = float(np.argmax(logp + (q[0] / eta if eta > 0 else 0.0)))
            return np.concatenate([np.clip(params["mean"][0], -1.0, 1.0), [g]]).astype(np.float32)
        return act

    success = {}
    for eta in etas:
        wins = sum(episode_outcome(run.eval_env, critic_gripper(eta), eval_seed(run.config.seed, e))[0]
                   for e in range(episodes))
        success[str(eta)] = wins / episodes
        print(f"eta_g {eta}: success {100 * wins / episodes:.0f} %", flush=True)
    return {"run": str(run_dir), "episodes": episodes, "ends": summary, "per_failure": ends,
            "critic_gripper_success": success}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--eta-g", type=float, nargs="*", default=[0.0, 1.0, 0.5, 0.25, 0.1])
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    result = measure(args.run, args.episodes, args.eta_g)
    print(json.dumps(result["ends"], indent=1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
