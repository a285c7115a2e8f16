"""robotime checked against peers on problems whose answer is known (``--comparison``).

- ``online``: robotime's MPO (student data only; the teacher it is given acts still and is
  only evaluated) learns a Gymnasium task for a budget of episodes, one gradient step per
  environment step; d3rlpy's SAC learns it for the same environment steps, with the same
  256 x 256 networks, batch size (256), discount (0.99) and update rate.
- ``offline``: on one mixed-quality Pendulum dataset (OFFLINE: episodes of a good policy,
  robotime MPO's seed-0 online run, among many uniformly random ones), robotime's CRR against
  its BC and against d3rlpy's CRR, the same networks, batch and number of updates.
- ``kickstart``: DAgger from the Jacobian-transpose teacher of examples/gymnasium_reacher.py,
  on Reacher-v5 (a task robotime does not ship); the student's success against the teacher's
  on the same evaluation episodes.

Every return is a deterministic policy's mean over the same 10 episodes (reset seeds
10000-10009). Per run, ``<out>/<comparison dir>/<library>[-method]-s<seed>.json`` holds the
figures (online runs: with the return of every training episode against the environment
steps before it, plotted in ``<out>/<task>.png``, and the ``n_step`` the run took);
``<out>/summary.json`` has one entry per comparison: task, setting, robotime's figure, the peer's,
the seeds. An online entry named by the task alone is robotime with its defaults (for these dense
rewards, one-step TD targets: robotime/run/env_defaults.py), one named ``<task>,<field>=<value>``
with a setting given. A finished run is read back, not trained again. Needs the ``bench`` extra
(see benchmarks/d3rlpy_baseline.py).

    python benchmarks/validation.py --task Reacher-v5 --seeds 0 1 2  # robotime's defaults
    python benchmarks/validation.py --task Pendulum-v1 --seeds 0 1 2
    python benchmarks/validation.py --task Reacher-v5 --seeds 0 1 2 --set n_step=5  # the paper's 5-step targets
    python benchmarks/validation.py --task Reacher-v5 --seeds 0 --set mpo_epsilon_mean=0.01 n_step=5  # a variant
    python benchmarks/validation.py --comparison offline --seeds 0 1 2
    python benchmarks/validation.py --comparison kickstart --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any, Callable

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np

from d3rlpy_baseline import D3RLPY_VERSION, import_d3rlpy  # beside this script
from robotime.config import RunConfig
from robotime.data.episodes import EpisodeStore
from robotime.distributions import ActionDistribution, ActionLayout
from robotime.policy import load_policy
from robotime.run.loop import train

# Per task: robotime's budget of episodes and the critic's support, [r_min, r_max] / (1 - 0.99).
TASKS: dict[str, dict[str, Any]] = {
    "Pendulum-v1": {"episodes": 100, "v_min": -1650.0, "v_max": 0.0},  # 200 steps, reward in [-16.3, 0]
    # MuJoCo: 50 steps, reward -(distance to the target) - |action|^2 in [-2.4, 0]; a policy that
    # reaches the target earns about -0.05 a step, so [-100, 0] holds its returns with room.
    "Reacher-v5": {"episodes": 200, "v_min": -100.0, "v_max": 0.0},
}
EVAL_SEEDS = range(10_000, 10_010)


class Still:
    """A teacher that holds every continuous dimension at the middle of its range."""

    def __init__(self, layout: ActionLayout):
        self.layout = layout

    def __call__(self, obs: dict[str, np.ndarray]) -> ActionDistribution:
        n, d = len(next(iter(obs.values()))), self.layout.arm_dims
        return ActionDistribution(np.zeros((n, d), np.float32), np.full((n, d), 0.3, np.float32),
                                  np.zeros((n, 0), np.float32))


def evaluation_return(act: Callable[[np.ndarray], np.ndarray], task: str) -> float:
    """The mean return of a deterministic policy over the evaluation episodes."""
    env, returns = gym.make(task), []
    for seed in EVAL_SEEDS:
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(act(obs))
            total, done = total + float(reward), terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def training_curve(lengths_and_returns: list[tuple[int, float]]) -> list[list[float]]:
    """[environment steps before the episode, its return] per training episode."""
    steps = np.cumsum([0] + [n for n, _ in lengths_and_returns])[:-1]
    return [[int(s), r] for s, (_, r) in zip(steps, lengths_and_returns)]


def robotime_mpo(task: str, seed: int, episodes: int, out: Path, **changed: Any) -> dict[str, Any]:
    """robotime's MPO on ``task``; ``changed``: RunConfig fields set otherwise (``--set``)."""
    spec = TASKS[task]
    config = RunConfig(**{"method": "mpo", "budget": episodes, "offline_fraction": 0.0, "updates_per_step": 1.0,
                          "batch_size": 256, "hidden": (256, 256), "critic_v_min": spec["v_min"],
                          "critic_v_max": spec["v_max"], "eval_episodes": 10, "eval_episodes_during": 1,
                          "eval_every": episodes, "seed": seed, **changed})
    layout = ActionLayout(int(gym.make(task).action_space.shape[0]), gripper=False)
    result = train(config, out / "run", env=gym.make(task), teacher=Still(layout))
    episodes = EpisodeStore(out / "run" / "online").load_all()
    curve = training_curve([(len(e["actions"]), float(np.sum(e["rewards"]))) for e, _ in episodes])
    policy = load_policy(out / "run", env=gym.make(task))  # acts in the task's own action bounds
    return {"library": "robotime", "method": "mpo", "env_steps": curve[-1][0] + len(episodes[-1][0]["actions"]),
            "n_step": RunConfig.load(out / "run" / "config.json").n_step,  # given, or fitted to the reward
            "wall_seconds": result["wall_seconds"], "curve": curve,
            "final_return": evaluation_return(policy.act, task)}


def d3rlpy_sac(task: str, seed: int, env_steps: int) -> dict[str, Any]:
    d3rlpy, why = import_d3rlpy()
    if d3rlpy is None:
        raise SystemExit(why)
    import time

    d3rlpy.seed(seed)
    env = gym.make(task)
    env.reset(seed=seed)
    encoder = d3rlpy.models.VectorEncoderFactory([256, 256])
    sac = d3rlpy.algos.SACConfig(batch_size=256, gamma=0.99, actor_encoder_factory=encoder,
                                 critic_encoder_factory=encoder).create(device=False)
    buffer = d3rlpy.dataset.create_fifo_replay_buffer(limit=env_steps, env=env)
    start = time.time()
    sac.fit_online(env, buffer, n_steps=env_steps, n_steps_per_epoch=1000, update_start_step=256,
                   logger_adapter=d3rlpy.logging.NoopAdapterFactory(), show_progress=False)
    curve = training_curve([(int(e.transition_count), float(np.sum(e.rewards))) for e in buffer.episodes])
    return {"library": f"d3rlpy {D3RLPY_VERSION}", "method": "sac", "env_steps": env_steps,
            "wall_seconds": time.time() - start, "curve": curve,
            "final_return": evaluation_return(lambda obs: sac.predict(obs[None].astype(np.float32))[0], task)}


# Offline RL on data whose answer is known: the good episodes are robotime MPO's seed-0 Pendulum
# policy with 5-step targets (the online comparison's run of that setting) acting by sampling; the
# bad ones are uniformly random.
OFFLINE = {"task": "Pendulum-v1", "good": 25, "random": 100, "updates": 10_000, "good_n_step": 5}
# Kickstarting: DAgger from examples/gymnasium_reacher.py's Jacobian-transpose teacher, all
# student episodes, one gradient step per environment step.
KICKSTART = {"task": "Reacher-v5", "budget": 100, "updates_per_step": 1.0}


def mixed_quality_store(out: Path, good_policy: Any, seed: int) -> tuple[Path, Any]:
    """A run directory whose teacher store holds OFFLINE's good and random Pendulum episodes
    (robotime reads a run's teacher episodes from ``<run>/offline`` when it was given its own
    environment), and the environment it was collected in."""
    from robotime.run.actors import rollout, teacher_actor
    from robotime.run.collect import SOURCE_KEYS, dataset_spec
    from robotime.run.contract import check_env
    from robotime.run.sources import recorded

    env = check_env(gym.make(OFFLINE["task"]))
    source = recorded(RunConfig(), env, good_policy).run.source()  # what the run records of these objects
    spec = dataset_spec(source, seed, env, "custom")  # what the run expects
    store = EpisodeStore(out / "offline", spec)
    meta = {**{k: spec[k] for k in SOURCE_KEYS if k in spec}, "policy": "teacher"}
    rng, layout = np.random.default_rng(0), ActionLayout(int(env.action_space.shape[0]), gripper=False)

    def uniform(obs: dict[str, np.ndarray]) -> tuple[np.ndarray, ActionDistribution]:
        return (rng.uniform(-1, 1, layout.arm_dims).astype(np.float32),
                ActionDistribution(np.zeros((1, layout.arm_dims), np.float32), np.ones((1, layout.arm_dims), np.float32),
                                   np.zeros((1, 0), np.float32)))

    actors = [teacher_actor(good_policy, rng)] * OFFLINE["good"] + [uniform] * OFFLINE["random"]
    for slot in range(len(store), len(actors)):
        store.begin_episode(meta)
        store.append(rollout(env, actors[slot], good_policy, seed=slot), {**meta, "seed": slot}, slot=slot)
    return out, env


def robotime_offline(method: str, seed: int, out: Path, good_policy: Any) -> dict[str, Any]:
    run_dir, env = mixed_quality_store(out, good_policy, seed)
    config = RunConfig(method=method, budget=OFFLINE["good"] + OFFLINE["random"], offline_fraction=1.0,
                       offline_updates=OFFLINE["updates"], batch_size=256, hidden=(256, 256),
                       critic_v_min=TASKS[OFFLINE["task"]]["v_min"], critic_v_max=TASKS[OFFLINE["task"]]["v_max"],
                       eval_episodes=10, seed=seed)
    result = train(config, run_dir, env=env, teacher=good_policy)
    policy = load_policy(run_dir, env=gym.make(OFFLINE["task"]))
    return {"library": "robotime", "method": method, "updates": OFFLINE["updates"],
            "wall_seconds": result["wall_seconds"], "final_return": evaluation_return(policy.act, OFFLINE["task"])}


def d3rlpy_offline(seed: int, store_dir: Path) -> dict[str, Any]:
    """d3rlpy's CRR (its defaults but the networks and batch) on the episodes of ``store_dir``."""
    d3rlpy, why = import_d3rlpy()
    if d3rlpy is None:
        raise SystemExit(why)
    import time

    d3rlpy.seed(seed)
    episodes = [d3rlpy.dataset.Episode(observations=e["obs"]["state"][:-1], actions=e["actions"],
                                       rewards=e["rewards"][:, None], terminated=bool(e["discounts"][-1] == 0.0))
                for e, _ in EpisodeStore(store_dir).load_all()]
    dataset = d3rlpy.dataset.create_infinite_replay_buffer(episodes=episodes)
    encoder = d3rlpy.models.VectorEncoderFactory([256, 256])
    crr = d3rlpy.algos.CRRConfig(batch_size=256, gamma=0.99, actor_encoder_factory=encoder,
                                 critic_encoder_factory=encoder).create(device=False)
    start = time.time()
    crr.fit(dataset, n_steps=OFFLINE["updates"], n_steps_per_epoch=1000, show_progress=False,
            logger_adapter=d3rlpy.logging.NoopAdapterFactory())
    space = gym.make(OFFLINE["task"]).action_space
    act = lambda obs: space.low + (crr.predict(obs[None].astype(np.float32))[0] + 1.0) * (space.high - space.low) / 2  # noqa: E731
    return {"library": f"d3rlpy {D3RLPY_VERSION}", "method": "crr", "updates": OFFLINE["updates"],
            "wall_seconds": time.time() - start, "final_return": evaluation_return(act, OFFLINE["task"])}


def kickstart(seed: int, out: Path) -> dict[str, Any]:
    """DAgger from the Reacher example's teacher: the student's and the teacher's success."""
    import importlib.util

    path = Path(__file__).parents[1] / "examples" / "gymnasium_reacher.py"
    module_spec = importlib.util.spec_from_file_location("gymnasium_reacher", path)
    example = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(example)
    result = example.run(out, method="dagger", budget=KICKSTART["budget"], offline_fraction=0.0,
                         updates_per_step=KICKSTART["updates_per_step"], batch_size=256, seed=seed,
                         eval_every=KICKSTART["budget"])
    return {"library": "robotime", "method": "dagger", "wall_seconds": result["wall_seconds"],
            **{k: result[k] for k in ("final_success", "success_ci95", "teacher_success", "teacher_ci95",
                                      "eval_episodes")}}


def run_or_load(path: Path, make: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    if path.exists():
        return json.loads(path.read_text())
    result = make()
    path.write_text(json.dumps(result) + "\n")
    return result


def plot(task: str, runs: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    colours = {"robotime": "tab:blue"}
    for run in runs:
        steps, returns = np.array(run["curve"]).T
        ax.plot(steps, returns, color=colours.get(run["library"], "tab:orange"), alpha=0.7,
                label=f"{run['library']} {run['method']} (seed {run['seed']})")
    ax.set(xlabel="environment steps", ylabel="training episode return", title=task)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_summary(out: Path, key: str, entry: dict[str, Any]) -> None:
    path = out / "summary.json"
    summary = json.loads(path.read_text()) if path.exists() else {}
    summary[key] = entry
    path.write_text(json.dumps(summary, indent=1) + "\n")


def online(task: str, seeds: list[int], episodes: int, out: Path, changed: dict[str, Any]) -> None:
    """robotime's MPO against d3rlpy's SAC, the same environment steps; with ``changed``
    RunConfig fields, robotime's runs go under ``<task>,<field>=<value>`` (SAC's are shared)."""
    name = ",".join([task, *(f"{k}={v:g}" for k, v in sorted(changed.items()))])
    task_dir = out / name
    task_dir.mkdir(parents=True, exist_ok=True)
    (out / task).mkdir(exist_ok=True)
    runs = []
    for seed in seeds:
        ours = run_or_load(task_dir / f"robotime-s{seed}.json", lambda: robotime_mpo(task, seed, episodes,
                                                                                      task_dir / f"s{seed}", **changed))
        peer = run_or_load(out / task / f"d3rlpy-s{seed}.json", lambda: d3rlpy_sac(task, seed, ours["env_steps"]))
        runs += [{**ours, "seed": seed}, {**peer, "seed": seed}]
        print(f"{task} seed {seed}: robotime MPO {ours['final_return']:.1f}, d3rlpy SAC {peer['final_return']:.1f} "
              f"after {ours['env_steps']} environment steps")
    plot(name, runs, out / f"{name}.png")
    finals = {lib: [r["final_return"] for r in runs if r["library"].startswith(lib)] for lib in ("robotime", "d3rlpy")}
    n_steps = sorted({r["n_step"] for r in runs if "n_step" in r})  # runs from before they recorded it have none
    write_summary(out, name, {"task": task, "setting": f"online RL, {ours['env_steps']} environment steps, "
                              "deterministic return over 10 episodes", "robotime": float(np.mean(finals["robotime"])),
                              **({"robotime_n_step": n_steps[0]} if len(n_steps) == 1 else {}),
                              "peer": float(np.mean(finals["d3rlpy"])), "peer_name": f"d3rlpy {D3RLPY_VERSION} SAC",
                              "seeds": seeds, "robotime_per_seed": finals["robotime"],
                              "peer_per_seed": finals["d3rlpy"]})


def offline(seeds: list[int], out: Path) -> None:
    """robotime's CRR against its BC and d3rlpy's CRR on one mixed-quality dataset."""
    task = OFFLINE["task"]
    task_dir = out / f"offline-{task}"
    task_dir.mkdir(parents=True, exist_ok=True)
    good_dir = out / f"{task},n_step={OFFLINE['good_n_step']}" / "s0"
    good_run = good_dir / "run"
    if not (good_run / "result.json").exists():
        robotime_mpo(task, 0, TASKS[task]["episodes"], good_dir, n_step=OFFLINE["good_n_step"])
    good = load_policy(good_run)
    finals: dict[str, list[float]] = {"crr": [], "bc": [], "d3rlpy": []}
    for seed in seeds:
        for method in ("crr", "bc"):
            run = run_or_load(task_dir / f"robotime-{method}-s{seed}.json",
                              lambda: robotime_offline(method, seed, task_dir / f"{method}-s{seed}", good))
            finals[method].append(run["final_return"])
        peer = run_or_load(task_dir / f"d3rlpy-crr-s{seed}.json",
                           lambda: d3rlpy_offline(seed, task_dir / f"crr-s{seed}" / "offline"))
        finals["d3rlpy"].append(peer["final_return"])
        print(f"offline {task} seed {seed}: robotime CRR {finals['crr'][-1]:.1f}, BC {finals['bc'][-1]:.1f}, "
              f"d3rlpy CRR {finals['d3rlpy'][-1]:.1f}")
    setting = (f"offline RL, {OFFLINE['good']} episodes of a good policy and {OFFLINE['random']} random ones, "
               f"{OFFLINE['updates']} updates, deterministic return over 10 episodes")
    write_summary(out, f"offline {task}: CRR against d3rlpy's CRR",
                  {"task": task, "setting": setting, "robotime": float(np.mean(finals["crr"])),
                   "peer": float(np.mean(finals["d3rlpy"])), "peer_name": f"d3rlpy {D3RLPY_VERSION} CRR",
                   "seeds": seeds, "robotime_per_seed": finals["crr"], "peer_per_seed": finals["d3rlpy"]})
    write_summary(out, f"offline {task}: CRR against BC",
                  {"task": task, "setting": setting, "robotime": float(np.mean(finals["crr"])),
                   "peer": float(np.mean(finals["bc"])), "peer_name": "robotime BC", "seeds": seeds,
                   "robotime_per_seed": finals["crr"], "peer_per_seed": finals["bc"]})


def kickstarting(seeds: list[int], out: Path) -> None:
    """robotime's DAgger against the teacher it learns from, on a task robotime does not ship."""
    task = KICKSTART["task"]
    task_dir = out / f"kickstart-{task}"
    task_dir.mkdir(parents=True, exist_ok=True)
    runs = [run_or_load(task_dir / f"robotime-dagger-s{seed}.json", lambda: kickstart(seed, task_dir / f"s{seed}"))
            for seed in seeds]
    for seed, run in zip(seeds, runs):
        print(f"kickstart {task} seed {seed}: DAgger {100 * run['final_success']:.0f} %, "
              f"teacher {100 * run['teacher_success']:.0f} % on the same {run['eval_episodes']} episodes")
    write_summary(out, f"kickstart {task}: DAgger against its teacher",
                  {"task": task, "setting": f"DAgger from a Jacobian-transpose teacher, {KICKSTART['budget']} student "
                   f"episodes, success over {runs[0]['eval_episodes']} episodes",
                   "robotime": float(np.mean([r["final_success"] for r in runs])),
                   "peer": float(np.mean([r["teacher_success"] for r in runs])), "peer_name": "the teacher",
                   "seeds": seeds, "robotime_per_seed": [r["final_success"] for r in runs],
                   "peer_per_seed": [r["teacher_success"] for r in runs]})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--comparison", choices=("online", "offline", "kickstart"), default="online")
    parser.add_argument("--task", choices=sorted(TASKS), default="Pendulum-v1", help="the online comparison's task")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, help="robotime's online budget (default: the task's in TASKS)")
    parser.add_argument("--set", nargs="+", default=[], metavar="FIELD=NUMBER",
                        help="online: robotime's RunConfig fields set otherwise, e.g. mpo_epsilon_mean=0.01")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/validation"))
    args = parser.parse_args()
    changed = {k: json.loads(v) for k, v in (item.split("=", 1) for item in args.set)}  # 48 an int, 0.01 a float
    if args.comparison == "online":
        online(args.task, args.seeds, args.episodes or TASKS[args.task]["episodes"], args.out, changed)
    elif args.comparison == "offline":
        offline(args.seeds, args.out)
    else:
        kickstarting(args.seeds, args.out)


if __name__ == "__main__":
    main()
