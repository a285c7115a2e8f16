"""Can the student's network learn from a state what the placement is worth, when told the outcome?

The critics trained on ministack triplet 2 do not see that red let go nearer blue's
centre line stacks more often (``research/diagnostics/placement_credit.py``). This benchmark asks
whether that is the reinforcement learning or the network: it plays ``--episodes``
teacher episodes (mode policy) whose x-y command, while carrying red near blue, is
shifted by a random ``delta`` in [-``--spread``, ``--spread``] (action units) toward the
centre line, so that where red lands varies independently of blue's yaw. It then fits,
by supervised learning on 80 % of the episodes, the success of each episode from the
state at the last step before the release:

- **network**: the students' observation encoder (the layer-norm MLP of
  ``robotime.agents.networks``, default sizes) and a logit, on the normalised student
  observation;
- **distance only**: a small MLP on red's distance from the centre line at the release
  (the quantity that decides success), as the reference.

and prints the held-out log-loss and accuracy of each against the base rate (the network
after 500, 2000 and 5000 updates, as a long fit may overfit), and the best network fit's
mean change of predicted success when the pinch and red are moved 0.375 and 0.75 cm
toward the centre line, beside the distance-only model's for the same move, and the
inputs that fit leans on most (mean |d logit / d input| times the input's spread). With
``--blue-frame`` the network also gets red's x-y position in blue's frame, a feature
ministack's observations lack. Writes
``research/results/placement_fit[_blue_frame].json`` (or ``--out``).

    python research/diagnostics/placement_fit.py [--episodes 1000] [--spread 0.6] [--blue-frame]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import flax.linen as nn
import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import optax

from placement_credit import centre_line_offset, moved_toward_centre, teacher_episode  # beside this script
from robotime.agents.networks import NetworkConfig, ObservationEncoder, make_obs_spec
from robotime.data.normalization import ObsNormalizer
from robotime.run.evaluate import eval_seed
from robotime.run.student import student_keys
from robotime.tasks.ministack.env import yaw_of
from robotime.tasks.registry import make_env
from robotime.teachers.scripted import STEP_SCALE, ScriptedTeacher

RESULTS = Path(__file__).parents[1] / "results"
BLUE_FRAME_KEY = "red_in_blue_frame"
NETWORK_STEPS = (500, 2000, 5000)


class Classifier(nn.Module):
    """The students' observation encoder and one logit."""

    spec: tuple
    config: NetworkConfig

    @nn.compact
    def __call__(self, obs: dict) -> jax.Array:
        return nn.Dense(1)(ObservationEncoder(self.spec, self.config)(obs))[:, 0]


class DistanceOnly(nn.Module):
    @nn.compact
    def __call__(self, distance: jax.Array) -> jax.Array:
        return nn.Dense(1)(jnp.tanh(nn.Dense(16)(distance[:, None])))[:, 0]


def fit(model: nn.Module, inputs, labels: np.ndarray, steps: int, seed: int) -> tuple:
    """Adam on the logistic loss, ``steps`` batches of 256; returns the parameters and the apply function."""
    params = model.init(jax.random.PRNGKey(seed), jax.tree.map(lambda x: x[:1], inputs))
    optimizer = optax.adam(3e-4)
    opt_state = optimizer.init(params)

    @jax.jit
    def step(params, opt_state, batch, y):
        loss, grads = jax.value_and_grad(lambda p: optax.sigmoid_binary_cross_entropy(model.apply(p, batch), y).mean())(
            params)
        updates, opt_state = optimizer.update(grads, opt_state)
        return optax.apply_updates(params, updates), opt_state, loss

    rng = np.random.default_rng(seed)
    for _ in range(steps):
        idx = rng.integers(0, len(labels), 256)
        params, opt_state, _ = step(params, opt_state, jax.tree.map(lambda x: x[idx], inputs), labels[idx])
    return params, jax.jit(model.apply)


def scores(logits: np.ndarray, labels: np.ndarray) -> dict:
    loss = float(optax.sigmoid_binary_cross_entropy(jnp.asarray(logits), jnp.asarray(labels)).mean())
    return {"log_loss": loss, "accuracy": float(np.mean((logits > 0) == (labels > 0.5)))}


def red_in_blue_frame(obs: dict[str, np.ndarray]) -> np.ndarray:
    """Red's x-y position relative to blue, in blue's own frame (m)."""
    poses = obs["objects"][:21].reshape(3, 7)
    yaw = float(yaw_of(poses[2, 3:7]))
    x, y = poses[0, :2] - poses[2, :2]
    return np.array([np.cos(yaw) * x + np.sin(yaw) * y, -np.sin(yaw) * x + np.cos(yaw) * y], np.float32)


def input_names(key: str, size: int) -> list[str]:
    """Readable names of a student observation's dimensions (``env.py``'s layout)."""
    names = {"proprio": ["pinch x", "pinch y", "pinch z", "yaw", "finger gap", "grasp flag", "sin 2 yaw", "cos 2 yaw"],
             "objects": [f"{o} {c}" for o in ("red", "green", "blue") for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]
             + [f"{o} - pinch {c}" for o in ("red", "green", "blue") for c in "xyz"]
             + [f"{o} turn {c}" for o in ("red", "green", "blue") for c in ("sin", "cos")],
             BLUE_FRAME_KEY: ["red in blue's frame x", "red in blue's frame y"]}.get(key, [])
    return names if len(names) == size else [f"{key} {i}" for i in range(size)]


def saliency(model: nn.Module, params, obs: dict[str, np.ndarray], top: int = 8) -> dict[str, float]:
    """The inputs the fit leans on: mean |d logit / d input| times the input's spread, largest first."""
    grads = jax.grad(lambda x: jnp.sum(model.apply(params, x)))(obs)
    rows = [(float(np.abs(np.asarray(grads[k][:, i])).mean() * obs[k][:, i].std()), name)
            for k in obs for i, name in enumerate(input_names(k, obs[k].shape[1]))]
    return {name: value for value, name in sorted(rows, reverse=True)[:top]}


def stack(states: list[dict], keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Batched observations of ``keys``; the key ``red_in_blue_frame`` is computed from each state."""
    return {k: np.stack([red_in_blue_frame(s) if k == BLUE_FRAME_KEY else s[k] for s in states]) for k in keys}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--spread", type=float, default=0.6)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--blue-frame", action="store_true",
                        help="also give the network red's x-y position in blue's frame (a feature ministack lacks)")
    parser.add_argument("--out", type=Path,
                        help="results file (default research/results/placement_fit[_blue_frame].json)")
    args = parser.parse_args()
    env, teacher = make_env("ministack", "2"), ScriptedTeacher("generalization")
    keys = student_keys(env.observation_space, "state") + ((BLUE_FRAME_KEY,) if args.blue_frame else ())
    spaces = {**env.observation_space.spaces, BLUE_FRAME_KEY: gym.spaces.Box(-1.0, 1.0, (2,), np.float32)}
    rng = np.random.default_rng(args.seed)
    states, distances, labels = [], [], []
    for ep in range(args.episodes):
        delta = float(rng.uniform(-args.spread, args.spread))
        success, last, observations, _ = teacher_episode(env, teacher, eval_seed(args.seed, ep), 0.035, delta)
        if last is not None:
            states.append(observations[last])
            distances.append(centre_line_offset(observations[last + 1]))
            labels.append(float(success))
    labels_arr, distances_arr = np.array(labels, np.float32), np.array(distances, np.float32)
    n_train = int(0.8 * len(labels))
    normalizer = ObsNormalizer.from_episodes([{"obs": stack(states[:n_train], keys)}], keys)
    obs = normalizer(stack(states, keys), keys)
    train, test = slice(0, n_train), slice(n_train, None)
    base = float(labels_arr[train].mean())
    result: dict = {"episodes": len(labels), "spread": args.spread, "blue_frame": args.blue_frame,
                    "success": float(labels_arr.mean()),
                    "base_rate": scores(np.full(len(labels_arr[test]), np.log(base / (1 - base))), labels_arr[test])}
    spec = make_obs_spec(spaces, keys)
    fits = {}  # gradient steps -> (held-out scores, parameters): a short fit may overfit less
    for steps in NETWORK_STEPS:
        params, apply = fit(Classifier(spec, NetworkConfig()), {k: v[train] for k, v in obs.items()},
                            labels_arr[train], steps, args.seed)
        fits[steps] = (scores(np.asarray(apply(params, {k: v[test] for k, v in obs.items()})), labels_arr[test]),
                       params)
    result["network"] = {str(steps): held for steps, (held, _) in fits.items()}
    best = min(fits, key=lambda steps: fits[steps][0]["log_loss"])
    d_params, d_apply = fit(DistanceOnly(), distances_arr[train] * 100, labels_arr[train], max(NETWORK_STEPS),
                            args.seed)
    result["distance_only"] = scores(np.asarray(d_apply(d_params, distances_arr[test] * 100)), labels_arr[test])
    held_out = states[n_train:]
    result["network_leans_on"] = saliency(Classifier(spec, NetworkConfig()), fits[best][1],
                                          {k: v[test] for k, v in obs.items()})
    p0 = jax.nn.sigmoid(apply(fits[best][1], normalizer(stack(held_out, keys), keys)))
    result["network_moved"] = {"fit_steps": best}
    for delta in (0.25, 0.5):
        moved = [moved_toward_centre(s, delta * STEP_SCALE[0]) for s in held_out]
        p = jax.nn.sigmoid(apply(fits[best][1], normalizer(stack(moved, keys), keys)))
        result["network_moved"][f"{100 * delta * STEP_SCALE[0]:.3f} cm"] = float(np.mean(p - p0))
    d0 = distances_arr[test]
    result["distance_only_moved"] = {  # the reference: the same move, seen by the distance-only model
        f"{100 * delta * STEP_SCALE[0]:.3f} cm": float(np.mean(
            jax.nn.sigmoid(d_apply(d_params, np.abs(d0 - delta * STEP_SCALE[0]) * 100))
            - jax.nn.sigmoid(d_apply(d_params, d0 * 100)))) for delta in (0.25, 0.5)}
    print(f"{result['episodes']} episodes, success {100 * result['success']:.0f} %; held-out "
          f"{len(labels) - n_train} episodes:", flush=True)
    rows = [("base rate", result["base_rate"])] + [(f"network, {k} steps", v) for k, v in result["network"].items()]
    for name, row in rows + [("distance only", result["distance_only"])]:
        print(f"  {name:20s} log-loss {row['log_loss']:.3f}, accuracy {100 * row['accuracy']:.0f} %")
    for moved_by, change in result["network_moved"].items():
        if moved_by != "fit_steps":
            print(f"  state moved {moved_by} toward the centre line changes predicted success by "
                  f"{100 * change:+.1f} points (network, {best} steps), "
                  f"{100 * result['distance_only_moved'][moved_by]:+.1f} points (distance only)")
    print(f"  the network ({best} steps) leans on: " + ", ".join(f"{name} {value:.2f}" for name, value in
                                                                result["network_leans_on"].items()))
    path = args.out or RESULTS / f"placement_fit{'_blue_frame' if args.blue_frame else ''}.json"
    path.write_text(json.dumps(result, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
