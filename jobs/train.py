"""Train one method on one scenario and seed: MAPPO with the STL reward and the shield, on Ray.

How to run::

    python -m jobs.train --scenario traffic_jam --method stl_guided --seed 0 --env-steps 20000
    python -m jobs.train --method maa2c --model gru     # a paper method by name; GRU actor and critic
    python -m jobs.train --method maa2c-stl-shield      # any cell: <algorithm>-<reward>-<shield|noshield>
    python -m jobs.train --scenario simple_spread2 --method mappo --eval-episodes 50   # an MPE task
    ray job submit --working-dir . -- python -m jobs.train --env-steps 20000   # on a cluster
    python -m jobs.train --resume <run id>   # continue a killed run from its last checkpoint
    python -m jobs.train --sampler rllib     # RLlib's own env runner instead of the batched one

With ``RAY_ADDRESS`` set (as under ``ray job submit``) it joins that cluster; otherwise it starts
Ray here with 2 CPUs. It logs to MLflow (:mod:`stlmarl.tracking`: ``$MLFLOW_TRACKING_URI`` or
``sqlite:///mlflow.db`` here): experiment = scenario, one run with the resolved config as params,
``train/...`` metrics per iteration at step = env steps (``time/...``: the iteration's seconds and
env steps/s, then the training's phases at its end), checkpoints every ``--checkpoint-every``
iterations and at the end (the last one as an artifact), ``learning_curves.png`` (STL return,
arrival rate, safety rate, shield interventions vs env steps), then an evaluation (greedy
``eval/...``, sampled ``eval_stochastic/...``, a GIF and the robustness of one episode, see
:mod:`jobs.evaluate`).

Results to expect (Traffic-jam, 3 agents, the defaults: STL reward, shield on, 300,000 env
steps, 2 runners x 8 envs on 2 cores; 500-800 env steps/s, 7-10 minutes): ``train/safety_rate``
1.0 and ``train/collisions`` 0 throughout (the shield); no arrivals and an STL return near -850
for the first ~150,000 env steps, then within ~30,000 steps a jump to 80-100% of agents arriving
and an STL return near -400; the greedy evaluation 82-97% arriving, the sampled one 93-100%
(docs/results.md, "Results to expect"). Iterations in which no episode ends show ``-``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import os
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

import yaml

from envs.scenarios import SCENARIOS, get_scenario
from jobs.run_config import CONFIG_ARTIFACT, TrainConfig, checked, spec_digest, write_config
from stlmarl.methods import ALGORITHMS, METHODS, Method, resolve_method
from stlmarl.rllib import MODELS, PPOSettings
from stlmarl.rllib.settings import SAMPLERS, MADDPGSettings
from stlmarl.stl import STLError, load_spec

# Ray, torch, highway-env and MLflow load after the command line is checked (in ``train`` and
# ``main``): a bad flag answers in about a second, not after 7 s of imports

if TYPE_CHECKING:
    from jobs.resume import Resume
    from stlmarl.tracking import TrackedRun


def parse_args(argv: list[str] | None = None) -> TrainConfig:
    parser = argparse.ArgumentParser(prog="python -m jobs.train", description=__doc__.split("\n\n")[0])
    defaults, ppo = TrainConfig, PPOSettings  # one place for every default: the dataclasses
    parser.add_argument(
        "--scenario",
        default=defaults.scenario,
        help=f"a built-in scenario ({', '.join(sorted(SCENARIOS))}) or your own as module:attribute, a "
        "Scenario object in a module importable from the working directory (default: %(default)s)",
    )
    parser.add_argument(
        "--method",
        default=Method(defaults.algorithm, defaults.reward, defaults.shield).name,
        help=f"what to train: a paper method ({', '.join(METHODS)}) or a cell "
        f"<algorithm>-<reward>-<shield|noshield> (algorithm in {', '.join(ALGORITHMS)}; reward stl or baseline, "
        "the env's hand reward), e.g. maa2c-stl-shield: MAA2C on the STL reward with the shield; the paper's "
        "maa2c is MAA2C on the hand reward (default: %(default)s; stlmarl.methods)",
    )
    for gone in ("--algorithm", "--reward", "--shield"):  # one flag names the method: --method
        parser.add_argument(gone, dest=f"gone_{gone[2:]}", help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument(
        "--env-steps", type=int, default=defaults.env_steps, help="default: the scenario's budget (traffic_jam 300,000)"
    )
    parser.add_argument("--env-runners", type=int, default=defaults.env_runners)
    parser.add_argument("--envs-per-runner", type=int, default=defaults.envs_per_runner)
    parser.add_argument("--per-agent-policies", action="store_true", help="one module per agent")
    parser.add_argument(
        "--model", choices=sorted(MODELS), default=defaults.model, help="actor and critic: MLPs or GRUs (mlp)"
    )
    parser.add_argument(
        "--sampler",
        choices=SAMPLERS,
        default=defaults.sampler,
        help="batched: every sub-env of a runner in one batch (default); rllib: RLlib's own env runner "
        "(--model gru always samples with rllib)",
    )
    parser.add_argument("--checkpoint-every", type=int, default=defaults.checkpoint_every)
    parser.add_argument("--eval-episodes", type=int, default=defaults.eval_episodes)
    parser.add_argument("--output", default=defaults.output)
    parser.add_argument("--experiment", default=defaults.experiment)
    parser.add_argument(
        "--env-config",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a keyword of the scenario's env, the value read as YAML (repeatable): --env-config n_agents=6",
    )
    parser.add_argument(
        "--spec",
        default=defaults.spec,
        metavar="PATH",
        help="train on your own STL spec file (YAML): the reward, the shield and the scenario's constants follow it "
        "(default: envs/specs/<scenario>.yaml)",
    )
    parser.add_argument(
        "--resume",
        metavar="RUN_ID",
        help="continue an unfinished run (crashed, killed) from its last checkpoint, in the same MLflow run, "
        "with its own config (run from the directory it was started in)",
    )
    parser.add_argument(
        "--train-batch-size",
        type=int,
        help=f"env steps per iteration (default {ppo.train_batch_size}); maddpg: rows per agent and update "
        f"(default {MADDPGSettings.train_batch_size})",
    )
    parser.add_argument(
        "--lr", type=float, help=f"default {ppo.lr}; maddpg: actor's and critic's (default {MADDPGSettings.actor_lr})"
    )
    args = parser.parse_args(argv)
    for factor in ("algorithm", "reward", "shield"):
        if getattr(args, f"gone_{factor}") is not None:
            parser.error(
                f"--{factor} is gone: --method names the method, a paper name or a cell "
                "<algorithm>-<reward>-<shield|noshield> (e.g. --method maa2c-stl-shield, --method mappo_noshield)"
            )
    try:
        base = resolve_method(args.method)
    except ValueError as exc:
        parser.error(str(exc))
    env_config = {}
    for item in args.env_config:
        key, sep, value = item.partition("=")
        if not sep or not key:
            parser.error(f"--env-config {item!r}: expected KEY=VALUE")
        try:
            env_config[key] = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            parser.error(f"--env-config {item!r}: the value is not YAML ({str(exc).splitlines()[0]})")
    algorithm = base.algorithm
    if ALGORITHMS[algorithm].settings == "maddpg":
        ppo_flags = {}
        maddpg_flags = {"train_batch_size": args.train_batch_size, "actor_lr": args.lr, "critic_lr": args.lr}
    else:
        ppo_flags = {
            "train_batch_size": ppo.train_batch_size if args.train_batch_size is None else args.train_batch_size,
            "lr": ppo.lr if args.lr is None else args.lr,
        }
        maddpg_flags = {}
    values = {
        "scenario": args.scenario,
        "algorithm": algorithm,
        "reward": base.reward,
        "shield": base.shield,
        "seed": args.seed,
        "env_steps": args.env_steps,
        "env_runners": args.env_runners,
        "envs_per_runner": args.envs_per_runner,
        "shared_policy": not args.per_agent_policies,
        "model": args.model,
        "sampler": args.sampler,
        "checkpoint_every": args.checkpoint_every,
        "eval_episodes": args.eval_episodes,
        "output": args.output,
        "experiment": args.experiment,
        "spec": args.spec,
        "env_config": env_config,
        "ppo": ppo_flags,
        "maddpg": {k: v for k, v in maddpg_flags.items() if v is not None},
    }
    try:
        return checked(**values)
    except ValueError as exc:
        parser.error(str(exc))


class BadInputError(ValueError):
    """A config the scenario's env refuses, found before any worker starts."""


def check_spec(spec_file: Path, env) -> list[str]:
    """Load ``spec_file`` and score it on ``env``'s first step, so that a bad spec fails here, on
    the driver, with its located error (:class:`stlmarl.stl.STLError`: line and column of a
    malformed formula, the known signals for an unknown one), before any worker starts.
    Returns the env's agents."""
    from stlmarl.metrics import EpisodeScore

    spec = load_spec(spec_file)
    _, infos = env.reset(seed=0)
    try:
        score = EpisodeScore(spec, env.possible_agents)
        score.start(infos)
        score.window.score()
        if score.credit is not None:  # credit: difference, on the env's counterfactual signals
            score.credit.window.score()
    except STLError as exc:
        raise STLError(f"{spec_file}: {exc}") from None
    return list(env.possible_agents)


def init_ray() -> None:
    """Join the cluster in ``$RAY_ADDRESS`` (``ray job submit``), else start a new local Ray on
    2 CPUs, every server on 127.0.0.1 (:func:`stlmarl.local_ray.start_local_ray`; a bare
    ``ray.init()`` would join whatever head ``ray start`` last started on this machine)."""
    import ray

    from stlmarl.local_ray import start_local_ray

    if ray.is_initialized():
        return
    if os.environ.get("RAY_ADDRESS"):
        ray.init()
    else:
        start_local_ray()


def train(config: TrainConfig, resume: Resume | None = None, *, tags: dict[str, str] | None = None) -> str:
    """Run ``config``; returns the MLflow run id. With ``resume`` (:func:`resumable`), continue
    that run: from its last checkpoint, in the same MLflow run, logging only the iterations past
    its last logged one. ``tags`` go on the run besides its own (a sweep's)."""
    config.validate()
    scenario = get_scenario(config.scenario)
    if config.env_steps is None:
        config = dataclasses.replace(config, env_steps=scenario.env_steps)
    spec_file = config.spec_file
    try:
        env = scenario.make_env(**config.env_kwargs)
    except STLError:  # the spec's own located error
        raise
    except (TypeError, ValueError) as exc:  # an unknown key, a bad value: the env says which
        raise BadInputError(f"env_config: {exc}") from exc
    agents = check_spec(spec_file, env)  # before any worker starts
    from stlmarl.tracking import open_store, run_page, serve_hint, start_run, tracking_uri, ui_address

    uri = tracking_uri()
    open_store(uri)  # StoreUnavailableError before any worker starts
    # the door is passed: Ray, RLlib and torch now
    from callbacks.stl import stl_callbacks
    from jobs.evaluate import evaluate_run_checkpoint
    from stlmarl.plots import learning_curves
    from stlmarl.rllib import algorithm_config, register_scenario_env, restore
    from stlmarl.tracking.provenance import provenance_tags

    init_ray()
    register_scenario_env(scenario.name, scenario.make_env)
    common = {
        "env": scenario.name,
        "env_config": {**config.env_kwargs, "run_seed": config.seed},
        "agents": agents,
        "callbacks": stl_callbacks(spec_file, reward=config.reward, flags=scenario.flags),
        "shield_spec": spec_file if config.shield else None,
        "shared_policy": config.shared_policy,
        "seed": config.seed * 1000,
        "env_runners": config.env_runners,
        "envs_per_runner": config.envs_per_runner,
    }
    resolved = {**dataclasses.asdict(config), "spec_file": str(spec_file), "agents": agents}
    settings = config.algorithm_settings()
    algo_config = algorithm_config(config.algorithm, settings=settings, sampler=config.sampler_used, **common)
    resolved[config.settings_group] = dataclasses.asdict(settings)
    resolved["sampler"] = config.sampler_used
    run_name = (
        resume.run_name
        if resume
        else f"{scenario.name}__{config.method}__{config.seed}__{time.strftime('%Y%m%d-%H%M%S')}"
    )
    out_dir = Path(config.output) / run_name
    tags = {
        **(provenance_tags() if resume is None else {}),  # the code and packages it was started from
        "scenario": config.scenario,
        "method": config.method,
        "spec_digest": spec_digest(spec_file),  # runs scored on the same terms share it (jobs.report)
        "algorithm": config.algorithm,
        "reward": config.reward,
        "shield": "on" if config.shield else "off",
        "seed": str(config.seed),
        "model": config.model,
        **(tags or {}),
    }
    experiment = config.mlflow_experiment
    with start_run(experiment, run_name, params=resolved, tags=tags, uri=uri, run_id=resume and resume.run_id) as run:
        print(f"MLflow run {run.run_id} in {uri} (experiment {experiment})", flush=True)
        run.outbox.directory = out_dir  # should the store be away at the end: its file beside the checkpoints
        if resume is None:
            with tempfile.TemporaryDirectory() as tmp:
                run.log_artifact(write_config(resolved, Path(tmp) / CONFIG_ARTIFACT))
            run.log_artifact(spec_file, "spec")  # the spec as trained on, whatever happens to the file later
        clock = Stopwatch()
        with clock("build"):  # the algorithm, its env runner actors, the first weight sync
            algo = algo_config.build_algo()
        history: list[tuple[int, dict]] = list(resume.history) if resume else []
        try:
            if resume and resume.checkpoint:
                print(f"resuming from {resume.checkpoint} (logged up to {resume.logged_steps} env steps)", flush=True)
                restore(algo, resume.checkpoint)
            first_step = resume.checkpoint_steps if resume else 0
            with clock("loop"):
                checkpoint, steps = _train_loop(algo, config, run, out_dir, history, resume=resume)
        finally:
            with clock("stop"):
                algo.stop()
        with clock("artifacts"):  # the checkpoint and the learning curves into the store
            run.log_artifact(checkpoint, "checkpoint")
            with tempfile.TemporaryDirectory() as tmp:
                curves = learning_curves(history, Path(tmp) / "learning_curves.png", run_name, headline(scenario))
                run.log_artifact(curves)
        if config.eval_episodes > 0:
            with clock("evaluation"):  # greedy and sampled episodes, the GIF and the robustness plot
                evaluate_run_checkpoint(run, checkpoint, config, step=steps)
        run.log_metrics({**clock.metrics(), "time/loop_env_steps": steps - first_step}, step=steps)
        print(f"time: {clock}", flush=True)
    hint = serve_hint(uri)
    page = run_page(ui_address(uri), run.experiment_id, run.run_id)
    print(f"done: run {run.run_id}; open {page}" + (f" after: {hint}" if hint else ""), flush=True)
    return run.run_id


def _train_loop(
    algo,
    config: TrainConfig,
    run: TrackedRun,
    out_dir: Path,
    history: list[tuple[int, dict]],
    *,
    resume: Resume | None = None,
) -> tuple[Path, int]:
    """Train to ``config.env_steps``; each iteration's (env steps, metrics) go to ``history`` too
    (after ``resume``: from its checkpoint's iteration, logging only past its last logged step)."""
    from stlmarl.rllib.loop import training_iterations

    scenario = get_scenario(config.scenario)
    logged = resume.logged_steps if resume else 0
    steps, start = (resume.checkpoint_steps if resume else 0), time.perf_counter()
    checkpoint = out_dir / "checkpoint_final"
    for it in training_iterations(
        algo, env_steps=config.env_steps, start_steps=steps, start_iteration=resume.iteration if resume else 0
    ):
        steps = it.env_steps
        if steps > logged:  # an iteration redone after a resume was logged the first time
            run.log_metrics(it.metrics, step=steps)
            history.append((steps, it.metrics))
        line = _progress(it.number, steps, config.env_steps, it.metrics, time.perf_counter() - start, scenario=scenario)
        print(line, flush=True)
        if config.checkpoint_every and it.number % config.checkpoint_every == 0:
            algo.save_to_path(str((out_dir / f"checkpoint_{it.number:05d}").resolve()))
    algo.save_to_path(str(checkpoint.resolve()))
    return checkpoint, steps


class Stopwatch:
    """Wall seconds of a training's phases (``with clock("build"): ...``), logged at its end as
    ``time/<phase>_s`` beside ``time/loop_env_steps`` (``jobs.reproduce`` estimates from them: the
    loop's env steps per second and the fixed cost of a training, everything but the loop)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}

    @contextlib.contextmanager
    def __call__(self, phase: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[phase] = self.seconds.get(phase, 0.0) + time.perf_counter() - start

    def metrics(self) -> dict[str, float]:
        return {f"time/{phase}_s": value for phase, value in self.seconds.items()}

    def __str__(self) -> str:
        return ", ".join(f"{phase} {value:.1f} s" for phase, value in self.seconds.items())


def headline(scenario) -> tuple[str, str] | None:
    """The scenario's headline metric as ``(train/<name>, label)`` (the last of its
    ``metrics``), for the learning curves; None if it declares none."""
    if not scenario.metrics:
        return None
    metric = scenario.metrics[-1]
    return metric.logged(), metric.label


def _progress(iteration: int, steps: int, total: int, metrics: dict, elapsed: float, *, scenario=None) -> str:
    def show(key: str, fmt: str = ".1f") -> str:  # "-": no episode ended in this iteration
        value = metrics.get(key, math.nan)
        return format(value, fmt) if math.isfinite(value) else "-"

    own = "  ".join(f"{m.column} {show(m.logged(), '.0%')}" for m in (scenario.metrics if scenario else ()))
    return (
        f"iter {iteration:4d}  env steps {steps:7d}/{total}  stl_return {show('train/stl_return')}  "
        f"safety {show('train/safety_rate', '.2f')}  {own}  "
        f"fallbacks {show('train/shield/fallback_share', '.1%')}  "
        f"{show('time/env_steps_per_s', '.0f')} steps/s  {elapsed:.0f} s"
    )


def main(argv: list[str] | None = None) -> None:
    door = argparse.ArgumentParser(prog="python -m jobs.train", add_help=False)  # --resume first
    door.add_argument("--resume", metavar="RUN_ID")
    known, rest = door.parse_known_args(argv)
    if known.resume is not None and rest:
        door.error(f"--resume continues the run with its own config; drop {' '.join(rest)}")
    config = parse_args(argv) if known.resume is None else None  # exits 2 on a bad flag
    from mlflow.exceptions import MlflowException

    from jobs.resume import resumable
    from stlmarl.tracking import StoreUnavailableError, open_store

    try:
        if config is not None:
            train(config)
        else:
            try:
                resumed = resumable(known.resume, open_store())
            except (MlflowException, ValueError) as exc:  # an unknown id, a finished run
                door.error(f"--resume {known.resume}: {str(exc).splitlines()[0]}")
            train(*resumed)
    except STLError as exc:  # a user's spec, checked on the driver before any worker starts
        door.error(f"spec: {exc}")
    except (BadInputError, StoreUnavailableError) as exc:  # the env's config, the store: before any worker
        door.error(str(exc))


if __name__ == "__main__":
    main()
