"""robotime checked against a peer on a problem whose answer is known: its MPO against d3rlpy 2.8.1's SAC.

For each seed, robotime's MPO (student data only; the teacher it is given acts still and is
only evaluated) learns a Gymnasium task for a budget of episodes, one gradient step per
environment step; d3rlpy's SAC learns the same task for the same number of environment steps,
with the same 256 x 256 networks, batch size (256), discount (0.99) and update rate. Each
deterministic policy is then evaluated on the same 10 episodes (reset seeds 10000-10009).
Per run, ``<out>/<task>/<library>-s<seed>.json`` holds the return of every training episode
against the environment steps before it and the final evaluation; ``<out>/<task>.png`` plots
the training returns; ``<out>/summary.json`` has one entry per task with both final returns.
A finished run is read back, not trained again. Needs the ``bench`` extra (see
benchmarks/d3rlpy_baseline.py).

    python benchmarks/validation.py --task Pendulum-v1 --seeds 0 1 2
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


def robotime_mpo(task: str, seed: int, episodes: int, out: Path) -> dict[str, Any]:
    spec = TASKS[task]
    config = RunConfig(method="mpo", budget=episodes, offline_fraction=0.0, updates_per_step=1.0,
                       batch_size=256, hidden=(256, 256), critic_v_min=spec["v_min"], critic_v_max=spec["v_max"],
                       eval_episodes=10, eval_episodes_during=1, eval_every=episodes, seed=seed)
    layout = ActionLayout(int(gym.make(task).action_space.shape[0]), gripper=False)
    result = train(config, out / "run", env=gym.make(task), teacher=Still(layout))
    episodes = EpisodeStore(out / "run" / "online").load_all()
    curve = training_curve([(len(e["actions"]), float(np.sum(e["rewards"]))) for e, _ in episodes])
    policy = load_policy(out / "run", env=gym.make(task))  # acts in the task's own action bounds
    return {"library": "robotime", "method": "mpo", "env_steps": curve[-1][0] + len(episodes[-1][0]["actions"]),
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=sorted(TASKS), default="Pendulum-v1")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, help="robotime's budget (default: the task's in TASKS)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/validation"))
    args = parser.parse_args()
    episodes = args.episodes or TASKS[args.task]["episodes"]
    task_dir = args.out / args.task
    task_dir.mkdir(parents=True, exist_ok=True)
    runs = []
    for seed in args.seeds:
        ours = run_or_load(task_dir / f"robotime-s{seed}.json", lambda: robotime_mpo(args.task, seed, episodes,
                                                                                      task_dir / f"s{seed}"))
        peer = run_or_load(task_dir / f"d3rlpy-s{seed}.json", lambda: d3rlpy_sac(args.task, seed, ours["env_steps"]))
        runs += [{**ours, "seed": seed}, {**peer, "seed": seed}]
        print(f"{args.task} seed {seed}: robotime MPO {ours['final_return']:.1f}, d3rlpy SAC {peer['final_return']:.1f} "
              f"after {ours['env_steps']} environment steps")
    plot(args.task, runs, args.out / f"{args.task}.png")
    summary_path = args.out / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    finals = {lib: [r["final_return"] for r in runs if r["library"].startswith(lib)] for lib in ("robotime", "d3rlpy")}
    summary[args.task] = {"task": args.task, "setting": f"online RL, {ours['env_steps']} environment steps, "
                          "deterministic return over 10 episodes", "robotime": float(np.mean(finals["robotime"])),
                          "peer": float(np.mean(finals["d3rlpy"])), "peer_name": f"d3rlpy {D3RLPY_VERSION} SAC",
                          "seeds": args.seeds, "robotime_per_seed": finals["robotime"], "peer_per_seed": finals["d3rlpy"]}
    summary_path.write_text(json.dumps(summary, indent=1) + "\n")


if __name__ == "__main__":
    main()
