"""The critic audit: does a run's critic rank actions the way Monte-Carlo rollouts do?

At states taken from a run's stored episodes (its student episodes, and the teacher
episodes it trained on when it has them, unless they are demonstrations, which hold no reset
seed to replay them from), ``audit_run`` draws K candidate actions from the prior the
method's improvement step scores (its mixture of behaviour or target policy and teacher;
for a method whose prior is the stored action, BC or CRR, from the current policy,
against which CRR's advantage is taken), and rolls each out M times in the simulator:
the candidate first, then the trained student (sampled actions, as the critic's TD
target assumes, or its mode where the run's ``td_next_action`` is "mode") to the end of
the episode. The Monte-Carlo return is the discounted sum of sparse rewards from the
state on. The critic's Q of each candidate is compared with it per state: the Spearman
rank correlation, and the regret of the critic's pick (the best candidate's MC return
minus that of the candidate with the highest Q).

States are restored exactly by replaying the stored episode: reset the environment
with the episode's seed (in its store metadata) and step its stored actions; the
simulator is deterministic, so the observation reached is the stored one. ``restore``
checks that it is, bit for bit, each time: before the critic scores the candidates and
again at the start of every rollout, so each Monte-Carlo return starts where the episode
was; an environment that does not replay its episodes (``StateNotRestored``) stops the
audit. The MC return ends with the episode (the critic bootstraps through the time
limit), so the audit compares ranks and differences, not levels.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import numpy as np
from scipy.stats import spearmanr

from robotime.agents.methods import sample_prior
from robotime.agents.networks import sample_actions
from robotime.data.episodes import EpisodeStore
from robotime.progress import progress_bar
from robotime.run.contract import episode_limit
from robotime.spaces import batch_obs


class StateNotRestored(ValueError):
    """Replaying a stored episode did not reach its stored observation, so an audit from
    there would score and roll out from a state the episode never visited."""


def restore(env: Any, seed: int, actions: np.ndarray, stored_obs: dict[str, np.ndarray] | None = None) -> dict:
    """Reset ``env`` with an episode's ``seed`` and replay its ``actions``; the observation
    reached. With ``stored_obs`` (the episode's observation there), check that every key of
    it is reached bit for bit, else raise ``StateNotRestored``."""
    obs, _ = env.reset(seed=seed)
    for action in actions:
        obs, *_ = env.step(action)
    if stored_obs is not None:
        differ = [k for k in stored_obs if k not in obs or not np.array_equal(obs[k], stored_obs[k])]
        if differ:
            raise StateNotRestored(
                f"replaying the {len(actions)} stored actions from seed {seed} did not reach the stored state "
                f"(keys {differ} differ): the environment is not deterministic, or the episode was collected "
                "with another version of it; audit a run whose episodes this robotime and MuJoCo collected")
    return obs


def _episodes(run: Any) -> list[tuple[EpisodeStore, int]]:
    """The stored episodes the audit takes states from, as (store, slot): the run's student
    episodes and the teacher episodes it trained on, the first ``n_offline`` of its dataset (a
    shared cache that a larger budget grew holds more); not demonstrations, which hold no reset
    seed to replay them from."""
    episodes = []
    if (run.out / "online").exists():
        online = EpisodeStore(run.out / "online")
        episodes += [(online, slot) for slot in online.indices()]
    if run.config.n_offline and not run.config.demonstrations and run.teacher_data_dir().exists():
        teacher = EpisodeStore(run.teacher_data_dir())
        episodes += [(teacher, slot) for slot in teacher.indices()[: run.config.n_offline]]
    return episodes


def audit_run(run_dir: str | Path, states: int = 40, candidates: int = 8, rollouts: int = 4, seed: int = 0,
              show_progress: bool = True, env: Any = None, teacher: Any = None) -> dict[str, Any]:
    """Audit a trained run's critic (see the module docstring); the per-state records and a summary.
    ``env`` and ``teacher`` replace the run's own, as ``run.trained.load_trained`` takes them."""
    from robotime.run.trained import load_trained

    run, learner, state = load_trained(run_dir, teacher=teacher, env=env)
    if not learner.method.needs_critic:
        raise ValueError(f"{run_dir} is a {learner.method.name} run, which has no critic to audit")
    episodes = _episodes(run)
    if not episodes:
        raise ValueError(f"{run_dir} holds no stored episodes to take states from")
    rng = np.random.default_rng(seed)
    gamma, mode = run.config.discount, run.config.td_next_action == "mode"
    key = jax.random.PRNGKey(seed)
    records = []
    with progress_bar(show_progress) as bar:
        task = bar.add_task("critic audit", total=states)
        for i in range(states):
            store, slot = episodes[rng.integers(len(episodes))]
            ep, meta = store.load(slot)
            t = int(rng.integers(len(ep["actions"])))
            obs_t = {k: v[t] for k, v in ep["obs"].items()}
            restore(run.env, int(meta["seed"]), ep["actions"][:t], obs_t)
            student_obs = run.student_obs(batch_obs(obs_t))
            current = learner.actor.apply(state.actor_params, student_obs)
            key, prior_key, roll_key = jax.random.split(key, 3)
            if learner.method.prior == "behaviour_actions":
                actions = sample_actions(current, prior_key, candidates)
            else:
                step = {"behaviour": {k: v[t][None] for k, v in ep["behaviour"].items()},
                        "teacher": {k: v[t][None] for k, v in ep["teacher"].items()}}
                target = (learner.actor.apply(state.target_actor_params, student_obs)
                          if learner.method.needs_target_actor else None)
                actions = sample_prior(learner.method, step, current, prior_key, candidates, target=target)
            q = np.asarray(learner.q_values(state.critic_params, student_obs, actions))[0]
            actions = np.asarray(actions)[0]
            mc = np.array([[_rollout_return(run, learner, state, int(meta["seed"]), ep["actions"][:t], obs_t, a,
                                            gamma, mode, jax.random.fold_in(roll_key, k * rollouts + m))
                            for m in range(1 if mode else rollouts)]  # a mode student repeats itself
                           for k, a in enumerate(actions)]).mean(axis=1)
            rho = spearmanr(q, mc).statistic if np.ptp(mc) > 0 and np.ptp(q) > 0 else float("nan")
            records.append({"source": store.spec.get("policy"), "slot": slot, "t": t, "q": q.tolist(),
                            "mc_return": mc.tolist(), "spearman": float(rho),
                            "regret": float(mc.max() - mc[int(np.argmax(q))]), "mc_spread": float(np.ptp(mc))})
            bar.update(task, advance=1)
    return {"run": str(run_dir), "method": learner.method.name, "td_next_action": run.config.td_next_action,
            "states": states, "candidates": candidates, "rollouts": rollouts, "seed": seed,
            "summary": summarise(records), "per_state": records}


def _rollout_return(run: Any, learner: Any, state: Any, seed: int, history: np.ndarray,
                    stored_obs: dict[str, np.ndarray], first: np.ndarray, gamma: float, mode: bool,
                    key: jax.Array) -> float:
    """Discounted sparse return of ``first`` then the student, from the state that replaying
    ``history`` from ``seed`` restores, checked to be the episode's ``stored_obs`` there."""
    env = run.env
    restore(env, seed, history, stored_obs)
    action, ret, discount = first, 0.0, 1.0
    limit = episode_limit(env)
    for step in range(limit + 1):
        obs, reward, terminated, truncated, _ = env.step(action)
        ret += discount * float(reward)
        discount *= gamma
        if terminated or truncated:
            return ret
        student_obs = run.student_obs(batch_obs(obs))
        if mode:
            action = np.asarray(learner.mode_action(state.actor_params, student_obs)[0])
        else:
            action = np.asarray(learner.act(state.actor_params, student_obs, jax.random.fold_in(key, step))[0][0])
    raise RuntimeError(f"an episode of {env} did not end within its {limit} steps")


def summarise(records: list[dict]) -> dict[str, Any]:
    """Median rank correlation, mean regret and the states where the critic does worst."""
    informative = [r for r in records if r["mc_spread"] > 0]
    rhos = [r["spearman"] for r in informative if np.isfinite(r["spearman"])]
    regrets = np.array([r["regret"] for r in records])
    worst = sorted(range(len(records)), key=lambda i: -records[i]["regret"])[:5]
    return {"states": len(records), "states_where_candidates_differ": len(informative),
            "median_spearman": float(np.median(rhos)) if rhos else None,
            "mean_regret": float(regrets.mean()), "mean_regret_where_candidates_differ":
                float(np.mean([r["regret"] for r in informative])) if informative else None,
            "share_critic_picks_best": float(np.mean(regrets <= 1e-9)),
            "mean_best_minus_mean_mc": float(np.mean([max(r["mc_return"]) - np.mean(r["mc_return"]) for r in records])),
            "worst_states": [{k: records[i][k] for k in ("source", "slot", "t", "regret", "spearman")} for i in worst]}


def audit_table(audit: dict[str, Any]) -> str:
    s = audit["summary"]
    lines = [f"critic audit of {audit['run']} ({audit['method']}, TD next action {audit['td_next_action']}): "
             f"{s['states']} states, {audit['candidates']} candidates, {audit['rollouts']} rollouts each",
             f"  states where the candidates' MC returns differ: {s['states_where_candidates_differ']}",
             f"  median Spearman rank correlation of Q and MC return there: {_fmt(s['median_spearman'])}",
             f"  critic picks the best candidate: {100 * s['share_critic_picks_best']:.0f} % of states",
             f"  mean regret of the critic's pick: {s['mean_regret']:.3f} (where candidates differ: "
             f"{_fmt(s['mean_regret_where_candidates_differ'])}); best minus mean candidate: "
             f"{s['mean_best_minus_mean_mc']:.3f}",
             "  worst states (source, slot, step, regret, rank correlation):"]
    lines += [f"    {w['source']:<8} {w['slot']:>5} {w['t']:>4} {w['regret']:7.3f} {_fmt(w['spearman'])}"
              for w in s["worst_states"]]
    return "\n".join(lines)


def _fmt(x: float | None) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.3f}"


def plot_audit(audit: dict[str, Any], path: str | Path) -> None:
    """Q against MC return (one colour per state), and the per-state rank correlations."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.5))
    colours = plt.cm.viridis(np.linspace(0, 1, len(audit["per_state"])))
    for r, colour in zip(audit["per_state"], colours):
        left.scatter(r["mc_return"], r["q"], s=12, color=colour)
    left.set_xlabel("Monte-Carlo return of the candidate, then the student")
    left.set_ylabel("critic's Q")
    left.set_title("candidates at each audited state (one colour a state)")
    rhos = [r["spearman"] for r in audit["per_state"] if np.isfinite(r["spearman"])]
    right.hist(rhos, bins=np.linspace(-1, 1, 21), color="tab:blue")
    right.set_xlabel("Spearman rank correlation of Q and MC return, per state")
    right.set_ylabel("states")
    right.set_title(f"{audit['method']}: median {_fmt(audit['summary']['median_spearman'])}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_audit(audit: dict[str, Any], out: str | Path) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "audit.json").write_text(json.dumps(audit, indent=2))
    (out / "audit.txt").write_text(audit_table(audit) + "\n")
    plot_audit(audit, out / "audit.png")
    return out
