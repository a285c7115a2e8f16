"""The ``robotime`` command line."""

from __future__ import annotations

import argparse
import difflib
import errno
import json
import os
import sys
import warnings
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from robotime.config import TrainingDiverged
from robotime.processes import WorkerDied


TEACHER_HELP = ("mastery, generalization, generalist (ministack's learned one), the path of a policy file "
                "(robotime export-policy) or trained run directory, or module:attribute, a teacher of one's own "
                "(the module on sys.path or a file: my_teachers.py:pd)")
TRAIN_TEACHER_HELP = (TEACHER_HELP + "; or bc:DATASET, BC trained on the demonstrations DATASET into the run's "
                      "teacher/ (which are then the teacher data too), or none, with --demonstrations alone")
ENV_HELP = ("an environment of one's own: a registered Gymnasium id (InvertedPendulum-v5) or module:attribute, a "
            "callable returning a gymnasium.Env (the module on sys.path or a file: my_envs.py:make)")
ENV_KWARGS_HELP = "the --env entry's keyword arguments, a JSON object (gymnasium.make's, max_episode_steps among them)"


def _layer_sizes(text: str) -> tuple[int, ...]:
    """``--hidden 256,256``: positive integers separated by commas."""
    try:
        sizes = tuple(int(x) for x in text.split(","))
    except ValueError:
        sizes = ()
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a list of layer sizes: give positive integers separated "
                                         "by commas, e.g. 256,256")
    return sizes


def _add_env_args(p: argparse.ArgumentParser, instead: str = "") -> None:
    """``--env ENTRY`` and ``--env-kwargs JSON``; ``instead``: what the env replaces, in words
    (the end of its help line)."""
    p.add_argument("--env", default="", metavar="ENTRY", help=ENV_HELP + instead)
    p.add_argument("--env-kwargs", default="{}", metavar="JSON", help=ENV_KWARGS_HELP)


def _add_task_args(p: argparse.ArgumentParser, triplet_all: bool = False) -> None:
    p.add_argument("--task", default="ministack", help="task name (default: ministack)")
    p.add_argument("--triplet", default="1", help="object triplet: 1-5, train, heldout" + (", or all" if triplet_all else ""))
    _add_env_args(p, ", in place of --task and --triplet")
    p.add_argument("--seed", type=int, default=0, help="seed of the episodes' resets (default 0)")


def _run_spec(args: argparse.Namespace, **settings: Any):
    """The ``RunSpec`` of a command's --task, --triplet or --env, --env-kwargs and ``settings``."""
    from robotime.config import RunSpec

    where = {"env": args.env, "env_kwargs": args.env_kwargs} if args.env else {"task": args.task,
                                                                              "triplet": args.triplet}
    return RunSpec(**where, **settings)


def teacher_policy(task: str, teacher: str, triplet: str, sampled_seed: int | None = None, gripper: str = "argmax",
                   env: str = "", env_kwargs: str = "{}"):
    """A state environment and the teacher's deterministic controller on it (mode arm,
    the gripper by the ``robotime.gripper`` rule; picklable by name), or, with
    ``sampled_seed``, actions sampled from its distribution by a generator of that seed. With
    ``env`` (an entry, with ``env_kwargs``) the environment is that one, read as runs read it
    (``robotime.run.contract``), and ``task`` and ``triplet`` are not used."""
    from robotime.config import RunSpec
    from robotime.gripper import DeterministicController
    from robotime.run.contract import check_env
    from robotime.run.sources import source_env, source_teacher
    from robotime.spaces import batch_obs

    spec = (RunSpec(env=env, env_kwargs=env_kwargs, teacher=teacher) if env else
            RunSpec(task=task, triplet=triplet, teacher=teacher))
    act = source_teacher(spec)
    env = check_env(source_env(spec, "state")) if env else source_env(spec, "state")
    if sampled_seed is None:
        return env, DeterministicController(act, gripper)
    rng = np.random.default_rng(sampled_seed)
    return env, lambda o: act(batch_obs(o)).sample(rng)[0]


def teacher_table(policy_for: Callable[[str], tuple[Any, Callable]], triplets: Sequence[str], episodes: int,
                  seed: int = 0, workers: int = 1, label: str = "teacher", show_progress: bool = True,
                  rows: str = "triplet") -> dict:
    """Success of a teacher's mode actions per triplet, ``{triplet: EvalResult.as_dict()}``,
    printing a line per triplet. ``policy_for(triplet) -> (env, policy)``; with ``workers``
    > 1 it must be picklable (a ``functools.partial`` of a module-level function). ``rows``
    names what the rows are (an env entry's one row: "env")."""
    from functools import partial

    from robotime.run.evaluate import evaluate, evaluate_in_parallel

    per_triplet = {}
    for triplet in triplets:
        description = f"{label} on {rows} {triplet}"
        if workers > 1:
            result = evaluate_in_parallel(partial(policy_for, triplet), episodes, seed=seed, workers=workers,
                                          description=description, show_progress=show_progress)
        else:
            env, policy = policy_for(triplet)
            result = evaluate(env, policy, episodes, seed=seed, description=description, show_progress=show_progress)
        per_triplet[triplet] = result.as_dict()
        lo, hi = result.ci95
        print(f"{rows} {triplet}: success {100 * result.success:5.1f} %  (95 % CI {100 * lo:.1f}-{100 * hi:.1f}, "
              f"any step {100 * result.any_step_success:.1f} %, {episodes} episodes)", flush=True)
    return per_triplet


def _teacher_eval(args: argparse.Namespace) -> int:
    from functools import partial

    from robotime.run.sources import teacher_version_of
    from robotime.tasks.registry import test_triplets

    spec = _run_spec(args, teacher=args.teacher)
    triplets = (args.env,) if args.env else test_triplets(args.task) if args.triplet == "all" else (args.triplet,)
    sampled_seed = args.seed if args.sampled else None
    acting = "sampled" if args.sampled else ("mode controller" if args.gripper == "argmax" else
                                             f"{args.gripper} controller (mode arm, {args.gripper} gripper)")
    per_triplet = teacher_table(partial(teacher_policy, args.task, args.teacher, sampled_seed=sampled_seed,
                                        gripper=args.gripper, env=spec.env, env_kwargs=spec.env_kwargs),
                                triplets, args.episodes, args.seed, args.workers, f"{args.teacher}, {acting}",
                                not args.quiet, rows="env" if args.env else "triplet")
    if args.json:
        where = ({"env": spec.env, "env_kwargs": spec.env_keywords} if spec.env else {"task": args.task})
        out = {**where, "teacher": args.teacher, "teacher_version": teacher_version_of(spec),
               "actions": acting, "episodes": args.episodes,
               **({"result": per_triplet[args.env]} if args.env else {"per_triplet": per_triplet})}
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


def _render(args: argparse.Namespace) -> int:
    import matplotlib.pyplot as plt

    if args.env:
        images, title = _rendered_entry(args), args.env
    else:
        from robotime.tasks.registry import make_env

        env = make_env(args.task, args.triplet, obs_mode="vision", image_size=args.size)
        obs, _ = env.reset(seed=args.seed)
        images, title = {k: v for k, v in obs.items() if v.dtype == np.uint8}, f"{args.task} triplet {args.triplet}"
    cams = list(images)
    fig, axes = plt.subplots(1, len(cams), figsize=(4 * len(cams), 4.3))
    for ax, cam in zip(np.atleast_1d(axes), cams):
        ax.imshow(images[cam])
        ax.set_title(f"{title}: {cam}")
        ax.axis("off")
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    if not args.env:
        env.close()  # a renderer left to the interpreter's exit outlives its EGL context
    print(f"wrote {args.out} ({', '.join(cams)})")
    return 0


def _rendered_entry(args: argparse.Namespace) -> dict[str, np.ndarray]:
    """The image an env entry renders after its reset (``render_mode="rgb_array"``, which a
    Gymnasium id is given unless --env-kwargs says otherwise), under the name "render"."""
    from robotime.entries import make_entry_env, split_entry

    kwargs = _run_spec(args).env_keywords
    if split_entry(args.env) is None:
        kwargs = {"render_mode": "rgb_array", **kwargs}
    env = make_entry_env(args.env, kwargs)
    env.reset(seed=args.seed)
    frame = env.render()
    env.close()
    if not isinstance(frame, np.ndarray) or frame.ndim != 3:
        raise ValueError(f"the env {args.env} rendered {type(frame).__name__}, not an image: make it with "
                         "render_mode='rgb_array' (--env-kwargs '{\"render_mode\": \"rgb_array\"}')")
    return {"render": frame}


def _collect(args: argparse.Namespace) -> int:
    from robotime.data.episodes import episode_success
    from robotime.run.collect import collect_teacher_episodes

    spec = _run_spec(args, teacher=args.teacher, seed=args.seed, obs_mode=args.obs_mode, image_size=args.image_size)
    store = collect_teacher_episodes(spec, args.episodes, args.out, show_progress=not args.quiet)
    success = np.mean([episode_success(ep) for ep, _ in store.episodes()])
    print(f"{len(store)} teacher episodes in {args.out} (success {100 * success:.1f} %)")
    return 0


def _export_minari(args: argparse.Namespace) -> int:
    import warnings

    from robotime.data.minari_io import export_minari

    with warnings.catch_warnings():  # Minari nags about optional metadata (author, permalink, eval env)
        warnings.filterwarnings("ignore", category=UserWarning, module="minari")
        dataset = export_minari(args.directory, args.out, env=args.env or None,
                                env_kwargs=_run_spec(args).env_keywords if args.env else None, minari_root=args.root)
    root = Path(args.root).resolve()
    print(f"exported {dataset.total_episodes} episodes ({dataset.total_steps} steps) as Minari dataset {args.out!r} "
          f"under {root}; load it with MINARI_DATASETS_PATH={root} and minari.load_dataset({args.out!r}), or "
          f"robotime import-minari {args.out} --root {args.root}")
    return 0


def _import_minari(args: argparse.Namespace) -> int:
    import warnings

    from robotime.data.minari_io import import_minari, minari_spec
    from robotime.run.datasets import store_name_of_spec

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=UserWarning, module="minari")
        out = (Path(args.dataset_cache) / store_name_of_spec(minari_spec(args.dataset_id, minari_root=args.root))
               if args.dataset_cache else Path(args.out))
        store = import_minari(args.dataset_id, out, minari_root=args.root)
    print(f"{len(store)} teacher episodes in {out}" + (
        f"; runs with --dataset-cache {args.dataset_cache} and the same task, triplet, teacher and seed train on them"
        if args.dataset_cache else ""))
    return 0


def _export_policy(args: argparse.Namespace) -> int:
    from robotime.policy import load_policy

    policy = load_policy(args.run)
    path = policy.save(args.out)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB, digest {policy.digest}): the {policy.source.get('method')} "
          f"student of {args.run}; use it with --teacher {path} or robotime.load_policy({str(path)!r})")
    return 0


def _boolean(text: str) -> bool:
    """``--mpo-per-dimension false``: true/false, yes/no or 1/0."""
    words = {"true": True, "yes": True, "1": True, "false": False, "no": False, "0": False}
    if text.lower() not in words:
        raise argparse.ArgumentTypeError(f"{text!r} is not true or false")
    return words[text.lower()]


def setting_type(name: str) -> Callable[[str], Any]:
    """How a setting's value is read from the command line."""
    from robotime.config import setting_kind

    return {tuple: _layer_sizes, bool: _boolean}.get(setting_kind(name), setting_kind(name))


def _add_run_config_args(p: argparse.ArgumentParser, skip: tuple[str, ...] = ()) -> None:
    """One option per setting (``--offline-fraction`` for ``offline_fraction``), in a
    section per part, each explained by its field's documentation."""
    from robotime.config import SETTING_FIELDS, setting_groups

    for title, names in setting_groups().items():
        group = p.add_argument_group(title)
        for name in (n for n in names if n not in skip):
            f = SETTING_FIELDS[name]
            doc = TRAIN_TEACHER_HELP if name == "teacher" else f.metadata["doc"]
            if name == "method":
                from robotime.agents.methods import METHODS

                doc += f": {', '.join(sorted(METHODS))}"
            default = ",".join(map(str, f.default)) if isinstance(f.default, tuple) else f.default
            default = "unset" if default == "" else default  # "none" is a teacher
            group.add_argument("--" + name.replace("_", "-"), dest=name, type=setting_type(name),
                               choices=f.metadata.get("choices"), metavar=name.upper(),
                               help=f"{doc} (default {default})".replace("%", "%%"))


def _given_config_fields(args: argparse.Namespace) -> dict:
    """The settings given on the command line."""
    from robotime.config import SETTINGS

    return {name: getattr(args, name) for name in SETTINGS if getattr(args, name, None) is not None}


def _run_config(args: argparse.Namespace):
    from robotime.config import SETTING_FIELDS, RunConfig
    from robotime.presets import preset_settings

    given = _given_config_fields(args)
    method = given.get("method", SETTING_FIELDS["method"].default)
    return RunConfig(**{**preset_settings(args.preset or [], method), **given})


def _train(args: argparse.Namespace) -> int:
    from robotime.run.loop import train

    config = _run_config(args)
    result = train(config, args.out, show_progress=not args.quiet, ray_address=args.ray_address)
    print(result_line(result, args.out))
    return 0


def _rate(success: float | None) -> str:
    """A success rate as printed; "none" for the teacher of a run on demonstrations alone."""
    return "none" if success is None else f"{100 * success:.1f} %"


def result_line(result: dict, out: str) -> str:
    """A run's result in one line: the deployed controller's success beside the teacher's
    under it, then the other ways the same student acts; the run's wall time and, where it
    was paced (``control_hz``), the robot time of its budget."""
    r, (lo, hi) = result, result["success_ci95"]
    robot = f", robot time {r['robot_seconds']:.1f} s" if "robot_seconds" in r else ""
    taught = r["teacher_success"] is not None  # a run on demonstrations alone has no teacher to evaluate

    def vs(name: str) -> str:
        return f" vs {100 * r[f'teacher_{name}_success']:.1f}" if taught else ""

    others = ", ".join(f"{name} {100 * r[f'final_{name}_success']:.1f}{vs(name)} %"
                       for name in ("mode", "switch") if name != r["deployed"] and f"final_{name}_success" in r)
    others += ("; " if others else "") + f"sampled {100 * r['final_sampled_success']:.1f} %"
    against = (f"vs teacher {100 * r['teacher_success']:.1f} %, both by the {r['deployed']} controller" if taught else
               f"by the {r['deployed']} controller, no teacher to compare (demonstrations alone)")
    return (f"{r['method']}: success {100 * r['final_success']:.1f} % (95 % CI {100 * lo:.1f}-{100 * hi:.1f}) "
            f"{against} ({others}); "
            f"{result['episodes_used']} episodes ({result['offline_episodes']} teacher, {result['online_episodes']} "
            f"student), {result['gradient_steps']} gradient steps, {result['wall_seconds']:.0f} s{robot}; results in "
            f"{out}")


def _study(args: argparse.Namespace) -> int:
    from robotime.config import setting_kind
    from robotime.study.grid import SWEEPABLE, make_grid, run_points, write_report

    args.sweep = args.sweep.replace("-", "_")
    if args.sweep not in SWEEPABLE:
        close = difflib.get_close_matches(args.sweep, SWEEPABLE, 1)
        raise ValueError(f"--sweep must name a setting of 'robotime train --help' (not the method, the seed or layer "
                         f"sizes); got {args.sweep!r}" + (f": did you mean {close[0]}?" if close else ""))
    read = setting_type(args.sweep)
    try:
        values = [read(v) for v in args.values]
    except (ValueError, argparse.ArgumentTypeError):
        raise ValueError(f"--values: {args.sweep} takes {setting_kind(args.sweep).__name__} values; got "
                         f"{args.values}") from None
    points = make_grid(_given_config_fields(args), args.methods, args.sweep, values, args.seeds, args.out)
    done = iter(range(1, len(points) + 1))

    def show(point, r: dict) -> None:
        print(f"[{next(done)}/{len(points)} new] {point.row} {args.sweep}={getattr(point.config, args.sweep)} "
              f"seed {r['seed']}: success {100 * r['final_success']:.1f} % (teacher {_rate(r['teacher_success'])}, "
              f"{r['deployed']} controller), "
              f"{r['wall_seconds']:.0f} s", flush=True)

    engine = "ray" if args.ray or args.ray_address else "processes"
    run_points(points, workers=args.workers, on_result=show, engine=engine, ray_address=args.ray_address)
    print(write_report(args.out))
    print(f"wrote {Path(args.out) / 'table.txt'} and {Path(args.out) / f'success_vs_{args.sweep}.png'}")
    return 0


def _report(args: argparse.Namespace) -> int:
    from robotime.study.grid import load_study, write_report

    print(write_report(args.directory))
    study, results = load_study(args.directory)
    print(f"{len(results)} finished runs; wrote table.txt, summary.json and success_vs_{study['param']}.png "
          f"in {args.directory}")
    return 0


def _replacements(args: argparse.Namespace, run: str) -> dict[str, Any]:
    """The env and teacher objects that --env and --teacher give a command on a finished run, in
    place of the run's own (for a run whose env or teacher was an object, or whose entry no longer
    imports); the run's files keep recording what it ran."""
    import dataclasses

    from robotime.config import RunConfig
    from robotime.entries import make_entry_env
    from robotime.run.sources import source_teacher

    objects: dict[str, Any] = {}
    if args.env:
        objects["env"] = make_entry_env(args.env, _run_spec(args).env_keywords)
    if args.teacher:
        spec = RunConfig.load(Path(run) / "config.json").run
        objects["teacher"] = source_teacher(dataclasses.replace(spec, teacher=args.teacher))
    return objects


def _audit(args: argparse.Namespace) -> int:
    from robotime.study.audit import audit_run, audit_table, write_audit

    audit = audit_run(args.run, states=args.states, candidates=args.candidates, rollouts=args.rollouts,
                      seed=args.seed, show_progress=not args.quiet, **_replacements(args, args.run))
    out = write_audit(audit, args.out or Path(args.run) / "audit")
    print(audit_table(audit))
    print(f"wrote {out / 'audit.json'}, {out / 'audit.txt'} and {out / 'audit.png'}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from robotime.run.trained import add_switch_evaluation

    for run in args.runs:
        r = add_switch_evaluation(run, **_replacements(args, run))
        print(f"{run}: success {100 * r['final_success']:.1f} % vs teacher {_rate(r['teacher_success'])}, both by the "
              f"{r['deployed']} controller (mode {100 * r['final_mode_success']:.1f} vs "
              f"{_rate(r['teacher_mode_success'])})", flush=True)
    return 0


def _upgrade_config(args: argparse.Namespace) -> int:
    from robotime.config import upgrade_config_file
    from robotime.run.results import upgrade_result
    from robotime.tasks.registry import TASKS

    files = [f for p in map(Path, args.paths) for f in (sorted(p.rglob("config.json")) if p.is_dir() else [p])]
    if not files:
        raise FileNotFoundError(f"no config.json under {' '.join(args.paths)}")
    for f in files:
        added = upgrade_config_file(f)
        print(f"{f}: " + (", ".join(f"{k}={v!r}" for k, v in added.items()) if added else "nothing missing"), flush=True)
        path = f.with_name("result.json")
        if path.exists():
            result = json.loads(path.read_text())
            gripper = result.get("task") in TASKS  # the built-in tasks have a gripper; a user's env's runs say
            upgraded = upgrade_result(result, gripper)
            if upgraded is not result:
                tmp = path.with_name(path.name + ".tmp")
                tmp.write_text(json.dumps(upgraded, indent=2))
                tmp.replace(path)
                unseen = (f"; its switch controller was never evaluated: 'robotime evaluate {f.parent}' adds it"
                          if gripper and upgraded["deployed"] == "mode" else "")
                print(f"{path}: success is the {upgraded['deployed']} controller's{unseen}", flush=True)
    return 0


def _demo(args: argparse.Namespace) -> int:
    from robotime.study.demo import run_demo

    run_demo(args.out, budget=args.budget, seed=args.seed, show_progress=not args.quiet)
    return 0


def _add_replacement_args(p: argparse.ArgumentParser, teacher: bool = True) -> None:
    """--env, --env-kwargs and (where the command uses the teacher) --teacher of a command on a
    finished run (``_replacements``)."""
    _add_env_args(p, "; in place of the run's own, for a run whose env was an object given in Python or whose "
                     "entry no longer imports")
    if teacher:
        p.add_argument("--teacher", metavar="TEACHER", help=TEACHER_HELP + "; in place of the run's own, likewise")
    else:
        p.set_defaults(teacher=None)


def build_parser() -> argparse.ArgumentParser:
    from robotime.agents.methods import METHODS
    from robotime.gripper import GRIPPER_RULES
    from robotime.presets import PRESETS

    parser = argparse.ArgumentParser(prog="robotime", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("train", help="one budgeted training run (resumes from --out)")
    p.add_argument("--preset", nargs="+", choices=sorted(PRESETS),
                   help="start from these named settings (robotime.presets: paper, rlpd, ibrl), in order; the "
                        "settings given here override them")
    _add_run_config_args(p)
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--ray-address", help="with --actors: run the actors on the Ray cluster at this address (e.g. "
                                         "auto); without it, the run starts a local Ray of --actors CPUs")
    p.set_defaults(func=_train)

    p = sub.add_parser("demo", help="teacher, BC, CRR and R-CRR on ministack triplet 1 with the generalist teacher: "
                                           "a table and a plot")
    p.add_argument("--out", default="runs/demo", help="directory of the demo's runs, table and plot")
    p.add_argument("--budget", type=int, default=200, help="episodes of robot time of each run")
    p.add_argument("--seed", type=int, default=0, help="seed of the runs")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_demo)

    p = sub.add_parser("study", help="a grid of runs over methods, one swept setting and seeds (resumes)")
    p.add_argument("--sweep", required=True, help="the swept setting: any of the settings below but the method, the "
                                                  "seed and layer sizes")
    p.add_argument("--values", nargs="+", required=True, help="the swept values")
    p.add_argument("--methods", nargs="+", required=True,
                   help=f"the rows: methods ({', '.join(sorted(METHODS))}), each optionally with presets, "
                        "METHOD+PRESET... (r-crr+paper, r-crr+ibrl); a row's presets override the settings below")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="the seeds of each point (default 0 1 2)")
    p.add_argument("--workers", type=int, default=1, help="runs in parallel (processes, or a local Ray's CPUs)")
    p.add_argument("--ray", action="store_true", help="run the points as Ray tasks on a local Ray that robotime "
                                                      "starts (the same directories and results)")
    p.add_argument("--ray-address", help="run the points as Ray tasks on the Ray cluster at this address (e.g. "
                                         "ray://head:10001 or auto); --out must be on a filesystem every node shares")
    p.add_argument("--out", required=True, help="study directory")
    _add_run_config_args(p, skip=("method", "seed"))
    p.set_defaults(func=_study)

    p = sub.add_parser("report", help="regenerate a study's table and figure from its stored results")
    p.add_argument("directory", help="study directory")
    p.set_defaults(func=_report)

    p = sub.add_parser("audit", help="compare a run's critic with Monte-Carlo rollouts of candidate actions")
    p.add_argument("run", help="run directory of a method with a critic")
    p.add_argument("--states", type=int, default=40, help="states taken from the run's stored episodes")
    p.add_argument("--candidates", type=int, default=8, help="actions per state, from the method's prior")
    p.add_argument("--rollouts", type=int, default=4, help="rollouts per candidate")
    p.add_argument("--seed", type=int, default=0, help="seed of the states and rollouts")
    p.add_argument("--out", help="output directory (default: RUN/audit)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_replacement_args(p, teacher=False)  # the audit rolls out the student alone
    p.set_defaults(func=_audit)

    p = sub.add_parser("evaluate", help="bring the result.json of finished runs of an older robotime to today's "
                                        "format, evaluating student and teacher with the switch rule where they lack it")
    p.add_argument("runs", nargs="+", help="finished run directories")
    _add_replacement_args(p)
    p.set_defaults(func=_evaluate)

    p = sub.add_parser("upgrade-config", help="rewrite run configs (and their results) written by an older robotime in "
                                              "today's format, each missing setting set to what runs did before it "
                                              "existed, each result's success the deployed controller's")
    p.add_argument("paths", nargs="+", help="config.json files, or directories to search for them (runs, studies)")
    p.set_defaults(func=_upgrade_config)

    p = sub.add_parser("teacher-eval", help="success rate of a teacher per triplet, with 95 %% CIs")
    _add_task_args(p, triplet_all=True)
    p.add_argument("--teacher", required=True, help=TEACHER_HELP)
    p.add_argument("--episodes", type=int, default=100, help="episodes per triplet")
    p.add_argument("--sampled", action="store_true", help="act with sampled actions instead of the mode")
    p.add_argument("--gripper", choices=GRIPPER_RULES, default="switch",
                   help="the gripper rule of the deterministic controller: switch (the deployed controller's, "
                        "robotime.gripper) or argmax (the paper's mode)")
    p.add_argument("--workers", type=int, default=1, help="processes running episodes in parallel")
    p.add_argument("--json", help="write the results to this JSON file")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_teacher_eval)

    p = sub.add_parser("collect", help="collect teacher episodes into an episode store (resumes)")
    _add_task_args(p)
    p.add_argument("--teacher", required=True, help=TEACHER_HELP)
    p.add_argument("--episodes", type=int, required=True, help="episodes the store should hold")
    p.add_argument("--out", required=True, help="store directory")
    p.add_argument("--obs-mode", default="state", choices=["state", "vision"],
                   help="vision also stores the two cameras (and the teacher's privileged state)")
    p.add_argument("--image-size", type=int, default=64, help="camera images are this many pixels square (vision)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_collect)

    p = sub.add_parser("export-minari", help="export an episode store as a Minari dataset")
    p.add_argument("directory", help="episode store directory")
    p.add_argument("--out", required=True, help="Minari dataset id, e.g. robotime/ministack-1-generalization-v0")
    p.add_argument("--root", default="minari", help="Minari datasets directory (default: ./minari)")
    _add_env_args(p, "; the environment the dataset recovers, in place of the store's own (for a store whose env "
                     "was an object given in Python, or whose entry no longer imports)")
    p.set_defaults(func=_export_minari)

    p = sub.add_parser("import-minari", help="read a Minari dataset written by export-minari back as teacher data")
    p.add_argument("dataset_id", help="the dataset's id, as export-minari printed it")
    p.add_argument("--root", default="minari", help="Minari datasets directory (default: ./minari)")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--out", help="the episode store to write")
    where.add_argument("--dataset-cache", help="a run's --dataset-cache: the store goes where its runs find it")
    p.set_defaults(func=_import_minari)

    p = sub.add_parser("export-policy", help="write a trained run's policy to one file (a teacher, or load_policy)")
    p.add_argument("run", help="run directory (finished or checkpointed)")
    p.add_argument("--out", required=True, help="policy file to write")
    p.set_defaults(func=_export_policy)

    p = sub.add_parser("render", help="save an image of each camera")
    _add_task_args(p)
    p.add_argument("--size", type=int, default=320, help="camera resolution in pixels (the task's cameras)")
    p.add_argument("--out", default="frames.png", help="the image to write")
    p.set_defaults(func=_render)
    return parser


def _headless_gl() -> None:
    """MuJoCo renders with EGL where there is no display; a MUJOCO_GL the user set wins."""
    if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ["MUJOCO_GL"] = "egl"


PACKAGE = Path(__file__).resolve().parent


def _one_line(command: str, show: Callable) -> Callable:
    """``warnings.showwarning`` that prints robotime's own warnings (an option the method
    ignores, a critic support too narrow) as one line on stderr, as its errors are; others as
    ``show`` does."""
    def showwarning(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, (UserWarning, RuntimeWarning)) and Path(filename).resolve().is_relative_to(PACKAGE):
            print(f"robotime {command}: warning: {message}", file=sys.stderr, flush=True)
        else:
            show(message, category, filename, lineno, file, line)

    return showwarning


def main(argv: list[str] | None = None) -> int:
    _headless_gl()
    args = build_parser().parse_args(argv)
    with warnings.catch_warnings():  # restores the warnings' display when the command ends
        warnings.showwarning = _one_line(args.command, warnings.showwarning)
        return _run_command(args)


def _run_command(args: argparse.Namespace) -> int:
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, TrainingDiverged, WorkerDied) as err:  # ConfigError, StoreError: ValueErrors
        print(f"robotime {args.command}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        if err.errno != errno.ENOSPC:
            raise
        print(f"robotime {args.command}: error: no space left on the device while writing {err.filename}; free "
              "some and run the same command again: every complete episode is kept, and a run resumes from its "
              "last complete checkpoint", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
