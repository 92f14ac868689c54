"""`ros2-pilco`: the command-line front end (learn, bench, launch, echo, ...).

Run `ros2-pilco <command> --help` for the options of each command.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path
from typing import Sequence


def _scenario(args: argparse.Namespace):
    from ros2_pilco.core.config.scenario import load_scenario

    scn = load_scenario(args.scenario)
    overrides = dict(kv.split("=", 1) for kv in (args.set or []))
    return scn.with_overrides(overrides) if overrides else scn


def _overrides(args: argparse.Namespace) -> dict[str, str]:
    """``--set KEY=VALUE`` arguments as a dict (a clear error for one without ``=``)."""
    bad = [kv for kv in (args.set or []) if "=" not in kv]
    if bad:
        raise ValueError(f"--set wants KEY=VALUE, got {bad[0]!r}")
    return dict(kv.split("=", 1) for kv in (args.set or []))


def _progress(max_trials: int):
    """A terminal progress display and the session hooks that feed it."""
    from ros2_pilco.core.learning.progress import ProgressHooks
    from ros2_pilco.terminal import ProgressDisplay

    display = ProgressDisplay()
    return display, ProgressHooks(max_trials, display.update)


def cmd_learn(args: argparse.Namespace) -> int:
    from ros2_pilco.core.learning.offline import run_learning
    from ros2_pilco.plots import learning_curve

    scn = _scenario(args)
    out = Path(args.out)
    trials = args.trials if args.trials is not None else scn.learning.max_trials
    print(f"{'resuming' if args.resume else 'learning'} {scn.name}: seed {args.seed}, {trials}"
          f" trials of {scn.horizon * scn.dt:.1f} s, {scn.controller.type} controller, output in {out}", flush=True)
    display, hooks = _progress(trials)
    try:
        summary = run_learning(scn, seed=args.seed, trials=args.trials, out=out, resume=args.resume,
                               progress=display.line, hooks=hooks)
    except KeyboardInterrupt:
        display.close()
        print(f"interrupted: the trials so far are in {out}; continue with the same command and --resume",
              file=sys.stderr, flush=True)
        raise
    display.close()
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    learning_curve(summary["trials"], out / "learning_curve.png", f"{scn.name}, seed {args.seed}")
    print(f"solved: {summary['solved']} (first at trial {summary['first_solved_trial']}), best cost "
          f"{summary['best_cost']:.3f}, wall {summary['wall_seconds']:.0f} s -> {out / 'summary.json'}", flush=True)
    return 0


def cmd_adapt(args: argparse.Namespace) -> int:
    from ros2_pilco.core.learning.adaptive import run_adaptive
    from ros2_pilco.plots import adaptation

    scn = _scenario(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    display, hooks = _progress(max(args.learn_trials, args.relearn_trials))
    try:
        summary = run_adaptive(scn, seed=args.seed, schedule=args.schedule, learn_trials=args.learn_trials,
                               relearn_trials=args.relearn_trials, operate_seconds=args.operate,
                               warm_start_trials=args.warm_start, eval_trials=args.eval_trials, out=out,
                               progress=display.line, hooks=hooks)
    finally:
        display.close()
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    adaptation(summary, out)
    print(f"triggered: {summary['triggered']} at t = {summary['trigger_time']}, sigma_hat = {summary['sigma_hat']}"
          f" -> {out / 'summary.json'}", flush=True)
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if args.name == "gp-training-scaling":
        from ros2_pilco.experiments import gp_scaling

        if args.executor != "local" or args.ray_address:
            raise ValueError("gp-training-scaling measures training times with its own worker processes; "
                             "run it alone, without --executor")

        s = gp_scaling.run(out, quick=args.quick, seeds=tuple(args.seeds or (0,)))
        for r in s["rows"]:
            print(f"n={r['n']:5d}: batched {r['batched_reduction_pct']:6.1f} %, "
                  f"multi-process {r['multiprocess_reduction_pct']:6.1f} % faster than one output at a time")
        print(f"-> {out / 'gp_scaling.json'}, {out / 'gp_scaling.png'}")
        return 0
    import importlib

    from ros2_pilco.experiments.executor import one_thread_per_worker

    one_thread_per_worker()  # before numpy loads: the same BLAS threading on every executor
    overrides = _overrides(args)
    module = importlib.import_module(f"ros2_pilco.experiments.{STUDY_MODULES[args.name]}")
    from ros2_pilco.terminal import UnitsDisplay

    display = UnitsDisplay()  # a bar of units done with the time left, in a terminal
    kwargs = dict(quick=args.quick, seeds=tuple(args.seeds or (0,)), scenario=args.scenario, overrides=overrides,
                  eval_trials=args.eval_trials, progress=display)
    if args.relearn_sigmas:
        if args.name != "apilco-vs-pilco":
            raise SystemExit("--relearn-sigmas applies to apilco-vs-pilco only")
        kwargs["relearn_sigmas"] = tuple(args.relearn_sigmas)
    for opt, names in (("grid", ("noise_study",)), ("sigma_pi", ("noise_study",)),
                       ("sigmas", ("apilco_vs_pilco",)), ("warm_starts", ("apilco_vs_pilco",))):
        if getattr(args, opt, None) is not None:
            if STUDY_MODULES[args.name] not in names:
                raise SystemExit(f"--{opt.replace('_', '-')} does not apply to {args.name}")
            kwargs[opt] = tuple(getattr(args, opt))
    from ros2_pilco.experiments.executor import make_executor

    executor = make_executor(args.executor, jobs=args.jobs, ray_address=args.ray_address, progress=display)
    try:
        kwargs["executor"] = executor
        s = (module.run(args.name, out, **kwargs) if STUDY_MODULES[args.name] == "noise_study"
             else module.run(out, **kwargs))
    finally:
        executor.close()
        display.close()
    c = s["cache"]
    print(f"{args.name}: {c['computed']} units computed, {c['reused']} reused from earlier runs, "
          f"{c.get('by_other_drivers', 0)} by other drivers ({args.executor} executor), "
          f"{s['wall_seconds']:.0f} s -> {out / (args.name + '.json')}", flush=True)
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from ros2_pilco.experiments.executor import make_executor, one_thread_per_worker

    one_thread_per_worker()
    from ros2_pilco.experiments import sweep

    grid = sweep.parse_grid(args.set or [])
    fixed = dict(kv.split("=", 1) for kv in (args.fix or []) if "=" in kv)
    if len(fixed) != len(args.fix or []):
        raise ValueError("--fix wants KEY=VALUE")
    out = Path(args.out)
    n = len(sweep.points(grid)) * len(args.seeds)
    print(f"sweep of {args.scenario}: {n} learning runs ({len(sweep.points(grid))} settings x {len(args.seeds)} "
          f"seeds) on the {args.executor} executor, output in {out}", flush=True)
    from ros2_pilco.terminal import UnitsDisplay

    display = UnitsDisplay()
    executor = make_executor(args.executor, jobs=args.jobs, ray_address=args.ray_address, progress=display)
    try:
        s = sweep.run(args.scenario, out, grid, seeds=tuple(args.seeds), trials=args.trials, fixed=fixed,
                      executor=executor, progress=display)
    finally:
        executor.close()
        display.close()
    c = s["cache"]
    print(f"sweep: {c['computed']} runs computed, {c['reused']} reused, {s['wall_seconds']:.0f} s -> "
          f"{out / 'sweep.csv'}, {out / 'sweep.png'}", flush=True)
    return 0


STUDY_MODULES = {"controller-choice": "controller_choice", "noise-variance": "noise_study",
                 "noise-skewness": "noise_study", "noise-kurtosis": "noise_study", "noise-extremes": "noise_study",
                 "apilco-vs-pilco": "apilco_vs_pilco"}
EXPERIMENTS = ("gp-training-scaling", *STUDY_MODULES)


def cmd_report(args: argparse.Namespace) -> int:
    from ros2_pilco.experiments.report import write_report

    md, html = write_report([Path(d) for d in args.dirs], Path(args.out))
    print(f"report -> {md}, {html}", flush=True)
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    if args.learning:
        from ros2_pilco import bench_learning

        return bench_learning.run(args.scenario, seeds=args.seeds, first_seed=args.first_seed, trials=args.trials,
                                  cold_cache=args.cold_cache, overrides=_overrides(args))
    from ros2_pilco import bench

    return bench.run(quick=args.quick)


def launch_specs(args: argparse.Namespace):
    """The node command lines `ros2-pilco launch` starts (launcher.describe's graph)."""
    from ros2_pilco.launcher import DEFAULT_PARAMS, NODE_MODULES, node_specs

    params = Path(args.params) if args.params else DEFAULT_PARAMS
    overrides: dict[str, dict[str, str]] = {n: {} for n in NODE_MODULES}
    if args.data_dir:
        overrides["learner"]["data_dir"] = args.data_dir
    if args.schedule:
        overrides["plant"]["noise.schedule"] = args.schedule
    if args.lockstep:
        overrides["plant"]["mode"] = "lockstep"
        overrides["plant"]["lockstep_max_rate"] = repr(float(args.lockstep_rate))
    for item in args.param or []:
        node, _, kv = item.partition(":")
        key, _, value = kv.partition("=")
        if node not in overrides or not key or not _:
            raise SystemExit(f"--param wants NODE:KEY=VALUE with NODE in {sorted(NODE_MODULES)}, got {item!r}")
        overrides[node][key] = value
    nodes = [args.plant_node if n == "plant" else n for n in args.nodes]
    return node_specs(nodes, namespace=args.namespace, params_file=params, overrides=overrides,
                      blas_threads=args.blas_threads, sim_time=args.sim_time, scenario=args.scenario)


def use_local_discovery() -> str:
    """Apply the ros2-pilco default ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (unless the
    environment chooses the range) to this process and its children; return the network line."""
    from ros2_pilco.launcher import discovery_defaults, network_summary

    defaulted = discovery_defaults(os.environ)
    os.environ.update(defaulted)
    return network_summary(os.environ, defaulted)


def cmd_launch(args: argparse.Namespace) -> int:
    from ros2_pilco.launcher import Launcher
    from ros2_pilco.telemetry.cli import launch_specs as telemetry_specs  # --record, --dashboard

    specs = launch_specs(args)
    first, last = telemetry_specs(args)
    print(f"[launch] graph {args.namespace}: {', '.join(s.name for s in specs)}; {use_local_discovery()}",
          flush=True)
    return Launcher(first + specs + last, respawn=args.respawn).run()


def cmd_echo(args: argparse.Namespace) -> int:
    from ros2_pilco.nodes.echo import main as echo_main

    print(f"[echo] {use_local_discovery()}", file=sys.stderr, flush=True)
    return echo_main(args.topic, count=args.count, namespace=args.namespace, timeout=args.timeout)


def cmd_relearn(args: argparse.Namespace) -> int:
    from ros2_pilco.nodes.relearn_client import main as relearn_main

    return relearn_main(sigma_pi=args.sigma_pi, warm_start_trials=args.warm_start, variance_trial=args.variance_trial,
                        reason=args.reason, namespace=args.namespace, timeout=args.timeout, cancel=args.cancel)


def cmd_confirm_reset(args: argparse.Namespace) -> int:
    from ros2_pilco.nodes.confirm import main as confirm_main

    return confirm_main(namespace=args.namespace, bridge=args.bridge, timeout=args.timeout)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ros2-pilco", description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging from the core")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def scenario_args(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--scenario", default="cartpole",
                        help="scenario name (cartpole, cartpole_toolbox, cartpole_rbf, second_order, first_order, "
                             "pendulum) "
                             "or a YAML file (it may start from another with 'extends: <name or file>')")
        sp.add_argument("--set", action="append", metavar="KEY=VALUE",
                        help="override a scenario setting, e.g. --set learning.policy_iters=50 (repeatable)")

    def executor_args(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--executor", choices=("local", "processes", "ray"), default="local",
                        help="where the units run: this process, --jobs worker processes, or a Ray cluster")
        sp.add_argument("--jobs", type=int, default=None,
                        help="workers (processes: default the CPU count; ray: CPUs of the private cluster, or "
                             "the most units in flight on --ray-address)")
        sp.add_argument("--ray-address", default=None,
                        help="host:port of a running Ray head node (`ray start --head`), or 'auto'; "
                             "default: a private one-machine cluster on loopback")

    sp = sub.add_parser("learn", help="run the PILCO loop offline in simulation",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                        description="Random trial(s), then train model / optimise policy / apply it, per trial. "
                                    "Writes summary.json, dataset.npz, model.npz, policy.npz, learning_curve.png, "
                                    "and trials.jsonl (one record per trial, so --resume can continue the run).")
    scenario_args(sp)
    sp.add_argument("--seed", type=int, default=0, help="seed of every random draw of the run")
    sp.add_argument("--trials", type=int, default=None, help="learning iterations (default: the scenario's max_trials)")
    sp.add_argument("--out", default="runs/learn", help="output directory")
    sp.add_argument("--resume", action="store_true",
                    help="continue the run in --out (after a crash or Ctrl-C, or to add trials) from its "
                         "trials.jsonl, dataset.npz, policy.npz and model.npz; needs the run's scenario and seed, "
                         "--trials counts all learning iterations, the ones done included. The continuation "
                         "draws new random numbers, so it is not bit-identical to an uninterrupted run")
    sp.set_defaults(func=cmd_learn)

    sp = sub.add_parser("adapt", help="A-PILCO offline: learn, operate under a noise schedule, detect, relearn",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                        description="Writes summary.json and sigma_tracking.png, chi2.png, cost_over_time.png "
                                    "(cf. Figs. 7-1/7-2). Schedule times count from the start of operation.")
    scenario_args(sp)
    sp.add_argument("--schedule", default="0.01,60:0.04", help="noise sigma schedule 'sigma0,t1:sigma1,...'")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--learn-trials", type=int, default=10, help="PILCO iterations before operation")
    sp.add_argument("--relearn-trials", type=int, default=8, help="PILCO iterations after a trigger")
    sp.add_argument("--warm-start", type=int, default=None,
                    help="initial relearning trials with the old policy (default: the scenario's)")
    sp.add_argument("--operate", type=float, default=160.0, help="seconds of operation")
    sp.add_argument("--eval-trials", type=int, default=20, help="trials to compare old and new policy")
    sp.add_argument("--out", default="runs/adapt")
    sp.set_defaults(func=cmd_adapt)

    sp = sub.add_parser("experiment", help="regenerate a thesis study (figures + CSV/JSON)",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                        description="Available: " + ", ".join(EXPERIMENTS) + ". Results are cached in --out, "
                                    "so an interrupted run resumes.")
    sp.add_argument("name", choices=EXPERIMENTS, help="which study")
    sp.add_argument("--out", default="runs/experiment", help="output directory")
    sp.add_argument("--quick", action="store_true", help="reduced version (minutes, for CI)")
    sp.add_argument("--seeds", type=int, nargs="+", default=None, help="seeds to average over")
    sp.add_argument("--scenario", default=None,
                    help="scenario of the learning studies (default: cartpole; second_order with --quick); "
                         "controller-choice: only the cases of this scenario")
    sp.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="scenario override applied last to every learning run, e.g. learning.policy_iters=5")
    sp.add_argument("--eval-trials", type=int, default=None,
                    help="evaluation trials per noise setting (default: 100; 10 with --quick)")
    sp.add_argument("--relearn-sigmas", type=float, nargs="+", default=None,
                    help="apilco-vs-pilco: noise sigmas (of 0.01 ... 0.1) that get an A-PILCO relearning session, "
                         "each a full learning session (default: all ten; PILCO is evaluated at all of them)")
    executor_args(sp)
    sp.add_argument("--grid", type=float, nargs="+", default=None,
                    help="noise-*: the settings to evaluate (default: the study's grid)")
    sp.add_argument("--sigma-pi", type=float, nargs="+", default=None,
                    help="noise-*: the sigma_eps,pi controllers to learn and evaluate (must include 0.01)")
    sp.add_argument("--sigmas", type=float, nargs="+", default=None,
                    help="apilco-vs-pilco: the noise sigmas where PILCO is evaluated (default 0.01 ... 0.1)")
    sp.add_argument("--warm-starts", type=int, nargs="*", default=None,
                    help="apilco-vs-pilco: the Fig. 7-7 curves (old-controller trials of 0, 1, 2); "
                         "none given: no Fig. 7-7")
    sp.set_defaults(func=cmd_experiment)

    sp = sub.add_parser("sweep", help="learn over a grid of scenario settings and seeds (table + plot)",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                        description="Every combination of the --set values is learned with every seed (as "
                                    "`ros2-pilco learn`); writes sweep.csv, sweep.json and sweep.png (success rate, "
                                    "interaction time to solve and best cost per setting, with 95 % intervals "
                                    "across seeds). Each run is one unit: an interrupted sweep resumes.")
    sp.add_argument("scenario", help="scenario name or YAML file")
    sp.add_argument("--set", action="append", metavar="KEY=V1,V2,...", required=True,
                    help="a swept setting and its values, e.g. --set controller.num_basis=10,50,100 (repeatable: "
                         "the grid is the product)")
    sp.add_argument("--fix", action="append", metavar="KEY=VALUE", help="a setting held fixed (repeatable)")
    sp.add_argument("--seeds", type=int, nargs="+", default=[0], help="seeds of every setting")
    sp.add_argument("--trials", type=int, default=None, help="learning iterations (default: the scenario's)")
    sp.add_argument("--out", default="runs/sweep", help="output directory")
    executor_args(sp)
    sp.set_defaults(func=cmd_sweep)

    sp = sub.add_parser("report", help="assemble experiment results into a Markdown + HTML report",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                        description="Collects every <name>.json and PNG in the given experiment directories, "
                                    "tabulates our numbers beside the thesis's and lists the settings used.")
    sp.add_argument("dirs", nargs="+", help="experiment output directories")
    sp.add_argument("--out", default="report.md", help="Markdown file (the HTML goes beside it)")
    sp.set_defaults(func=cmd_report)

    sp = sub.add_parser("bench", help="print speed figures (rollout gradient, GP training, policy evaluation; "
                        "--learning: whole learning runs)", formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    sp.add_argument("--quick", action="store_true", help="fewer repetitions, skip n = 1000")
    sp.add_argument("--learning", action="store_true",
                    help="time seeded offline learning runs (stop when solved): success, time to solve, wall split")
    sp.add_argument("--scenario", default="cartpole", help="--learning: the scenario to learn")
    sp.add_argument("--seeds", type=int, default=5, help="--learning: how many seeded runs")
    sp.add_argument("--first-seed", type=int, default=1, help="--learning: the first seed")
    sp.add_argument("--trials", type=int, default=None,
                    help="--learning: policy-trial budget (None: the scenario's max_trials)")
    sp.add_argument("--cold-cache", action="store_true", help="--learning: every run with an empty JAX compile cache")
    sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="--learning: scenario overrides")
    sp.set_defaults(func=cmd_bench)

    from ros2_pilco.launcher import DEFAULT_NAMESPACE, DEFAULT_NODES, DEFAULT_SCENARIO, SIM_TIME_CHOICES

    sp = sub.add_parser("launch", help="start the ROS 2 nodes as separate processes",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                        description="Starts plant, controller, monitor and learner (or --nodes ...), prefixes their "
                                    "output, forwards Ctrl-C, and exits non-zero if a node dies unexpectedly. "
                                    "Discovery stays on this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) unless "
                                    "the environment sets ROS_AUTOMATIC_DISCOVERY_RANGE (docs/network.md).")
    sp.add_argument("--scenario", default=DEFAULT_SCENARIO, help="scenario name or YAML file, given to every node")
    sp.add_argument("--params", default=None, help="ROS 2 parameters YAML (default: the packaged config/pilco.yaml)")
    sp.add_argument("--nodes", nargs="+", default=list(DEFAULT_NODES), help="which nodes to start")
    sp.add_argument("--plant-node", choices=("plant", "bridge"), default="plant",
                    help="the node in the plant's place: the simulation, or the bridge to a robot (docs/robot.md)")
    sp.add_argument("--namespace", default=DEFAULT_NAMESPACE, help="namespace of the whole graph")
    sp.add_argument("--sim-time", default="auto", choices=SIM_TIME_CHOICES,
                    help="use_sim_time of every node; auto: on when the simulated plant is started (it "
                         "publishes /clock), off for a real robot")
    sp.add_argument("--respawn", action="store_true", help="restart a node that dies instead of stopping")
    sp.add_argument("--data-dir", default=None, help="learner data directory (journal, trials, model, policy)")
    sp.add_argument("--schedule", default=None,
                    help="plant noise schedule, e.g. '0.01,60:0.04' (sigma 0.04 from t=60 s)")
    sp.add_argument("--lockstep", action="store_true", help="plant steps as soon as each command arrives")
    sp.add_argument("--lockstep-rate", type=float, default=50.0,
                    help="with --lockstep: at most this many plant steps per wall second (0: unlimited)")
    sp.add_argument("--param", action="append", metavar="NODE:KEY=VALUE", help="any node parameter (repeatable)")
    sp.add_argument("--blas-threads", type=int, default=1,
                    help="BLAS/OpenMP threads per node (OPENBLAS/OMP/MKL_NUM_THREADS, unless already set in the "
                         "environment); 0: leave the environment alone")
    from ros2_pilco.telemetry.cli import add_commands, add_launch_arguments

    add_launch_arguments(sp)
    sp.set_defaults(func=cmd_launch)

    sp = sub.add_parser("confirm-reset", help="confirm an operator reset: the robot is in its initial state",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                        description="A robot bridge with reset.mode operator waits, at every new episode, until a "
                                    "person has brought the robot to its initial state and confirms here.")
    sp.add_argument("--namespace", default="/pilco")
    sp.add_argument("--bridge", default="bridge", help="the bridge node's name (relative to --namespace)")
    sp.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the bridge")
    sp.set_defaults(func=cmd_confirm_reset)

    sp = sub.add_parser("echo", help="print messages of a topic (like `ros2 topic echo`)",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    sp.add_argument("topic", help="topic name, relative to --namespace unless it starts with '/'")
    sp.add_argument("--namespace", default="/pilco")
    sp.add_argument("--count", type=int, default=0, help="stop after this many messages (0: run until Ctrl-C)")
    sp.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for a publisher to appear")
    sp.set_defaults(func=cmd_echo)

    sp = sub.add_parser("relearn", help="ask the learner for a learning session and follow it (Relearn action)",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                        description="Sends a goal to <namespace>/learner/relearn and shows its feedback as a progress "
                                    "bar; Ctrl-C cancels the session (the policy at hand stays in operation).")
    sp.add_argument("--sigma-pi", type=float, default=0.0,
                    help="sigma_eps,pi of the new policies (<= 0: keep the current one)")
    sp.add_argument("--warm-start", type=int, default=0, help="initial trials run with the current policy")
    sp.add_argument("--variance-trial", action="store_true", help="first estimate sigma in a zero-input trial")
    sp.add_argument("--reason", default="request from the command line")
    sp.add_argument("--cancel", action="store_true", help="cancel the running session instead")
    sp.add_argument("--namespace", default="/pilco")
    sp.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for the learner")
    sp.set_defaults(func=cmd_relearn)
    add_commands(sub)  # record, plot, dashboard
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f"ros2-pilco {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
