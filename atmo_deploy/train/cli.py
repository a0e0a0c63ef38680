"""`atmo-train`: domain-randomised PPO for morpho-transition, and `atmo-train eval`.

    atmo-train [--config FILE] [--randomization randomization.yaml] [--vehicle vehicle.yaml]
               [--seed S] [--device cpu|cuda] [--resume] -o runs/NAME
    atmo-train eval --policy DIR_OR_FILE [--episodes N] [--push/--no-push]
               [--randomize/--nominal] [--motor-time-constant S] [--delay-steps K]
               [--vehicle vehicle.yaml] [--seed S] [--edges] [--json]
    atmo-train compare RUN_DIR [RUN_DIR ...] [--figure curves.png] [--record-in BUNDLE] [--json]
    atmo-train recipe RECIPE.yaml [--seed S] [--vehicle vehicle.yaml] [--device cpu|cuda]
               [--resume] [--no-progress] -o DIR
    atmo-train sweep --seeds 0-4 [--set SECTION.KEY=V1,V2 ... | --recipe RECIPE.yaml]
               [--address auto|HOST:PORT] -o DIR
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from atmo_deploy.errors import AtmoError, run_cli
from atmo_deploy.train.domain import DomainRanges, default_ranges, ranges_from_randomization
from atmo_deploy.vehicle import Vehicle, load_vehicle


def _ranges(path: str | None, vehicle: Vehicle) -> DomainRanges:
    if path is None:
        return default_ranges(vehicle)
    from atmo_deploy.sysid.randomization import load_randomization

    return ranges_from_randomization(load_randomization(path))


def _train(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="atmo-train", description="Train a morpho-transition policy (PPO, MuJoCo batch) "
        "and export a policy bundle into OUT/policy. 'atmo-train eval --help' evaluates one, "
        "'atmo-train compare --help' compares runs, 'atmo-train recipe --help' runs a "
        "curriculum of segments.")
    parser.add_argument("--config", help="YAML overrides of the training config")
    parser.add_argument("--randomization", help="randomization.yaml from atmo-sysid "
                        "(default: the paper's ranges)")
    _add_seed_vehicle_device(parser)
    parser.add_argument("--resume", action="store_true",
                        help="continue from OUT/checkpoint.pt")
    parser.add_argument("--from", dest="start_from", metavar="RUN",
                        help="start OUT as a new segment of the run directory RUN (its "
                        "networks, optimiser, env-steps and curve, under this --config: a "
                        "curriculum step); OUT exports the best of its own evaluations")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("-o", "--output", required=True, help="run directory")
    args = parser.parse_args(argv)

    from atmo_deploy.train.config import load_config
    from atmo_deploy.train.runner import CHECKPOINT_FILE, train

    out = Path(args.output)
    if (out / CHECKPOINT_FILE).exists() and not args.resume:
        raise AtmoError(f"{out} already holds a run; pass --resume to continue it or choose "
                        "another -o")
    if args.start_from is not None and not (Path(args.start_from) / CHECKPOINT_FILE).is_file():
        raise AtmoError(f"--from {args.start_from}: no {CHECKPOINT_FILE} there (a run "
                        "directory of atmo-train)")
    _check_device(args.device)
    config = load_config(args.config)
    vehicle = load_vehicle(args.vehicle)
    ranges = _ranges(args.randomization, vehicle)
    result = train(config, vehicle, ranges, out, seed=args.seed,
                   randomization_source=args.randomization, progress=not args.no_progress,
                   device=args.device, start_from=args.start_from)
    e = result.evaluation
    print(f"policy bundle: {result.bundle}")
    print(f"trained {result.env_steps} env steps in {result.wall_s:.0f} s; deterministic eval "
          f"({e['episodes']} randomised episodes with pushes): success {e['success_rate']:.3f}, "
          f"touchdown tilt {e['touchdown_tilt_deg_mean']} deg, "
          f"touchdown speed {e['touchdown_speed_mean']} m/s")
    return 0


def _add_seed_vehicle_device(parser: argparse.ArgumentParser) -> None:
    """The options that ``atmo-train`` and ``atmo-train recipe`` share."""
    parser.add_argument("--vehicle", help="vehicle.yaml (default: ATMO)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the networks and the environments (default 0)")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu",
                        help="where the networks train (simulation is always on the CPU)")


def _check_device(device: str) -> None:
    """A one-line error for --device cuda without a CUDA device."""
    if device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise AtmoError("--device cuda: no CUDA device is available to torch here")


def _recipe(argv: list[str]) -> int:
    """`atmo-train recipe`: every segment of a curriculum recipe for one seed."""
    parser = argparse.ArgumentParser(
        prog="atmo-train recipe", description="Train a curriculum recipe: its segments one "
        "after the other, each started from the checkpoint of the one before (atmo-train "
        "--from), into OUT/segment-1 ... OUT/segment-N; the last one's policy/ is the bundle.")
    parser.add_argument("recipe", help="recipe YAML (schema atmo-recipe/1, e.g. "
                        "policies/atmo/recipe.yaml)")
    _add_seed_vehicle_device(parser)
    parser.add_argument("--resume", action="store_true",
                        help="continue OUT: skip its finished segments, resume the interrupted "
                        "one")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("-o", "--output", required=True, help="recipe output directory")
    args = parser.parse_args(argv)

    from atmo_deploy.train.recipe import run_recipe

    _check_device(args.device)
    bundle = run_recipe(args.recipe, args.output, seed=args.seed, resume=args.resume,
                        vehicle_path=args.vehicle, device=args.device,
                        progress=not args.no_progress)
    print(f"policy bundle: {bundle}")
    return 0


def _eval(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="atmo-train eval", description="Evaluate a policy bundle deterministically on "
        "randomised episodes (all in one MuJoCo batch).")
    parser.add_argument("--policy", required=True, help="bundle directory, policy.onnx or .pt")
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--push", action=argparse.BooleanOptionalAction, default=True,
                        help="random pushes (the --disturbance model)")
    parser.add_argument("--disturbance", default="paper",
                        help="disturbance model of the random pushes: paper (default, the "
                        "quality bar's), released-2db3e793, released-head, white, bias, none, or "
                        "a pulse joined to white and/or bias by + (docs/training.md)")
    parser.add_argument("--randomize", dest="randomize", action="store_true", default=True,
                        help="randomised c_T, c_M, T_m, tilt rate, latency (default)")
    parser.add_argument("--nominal", dest="randomize", action="store_false",
                        help="nominal parameters")
    parser.add_argument("--motor-time-constant", type=float,
                        help="fix T_m (s) in every episode")
    parser.add_argument("--delay-steps", type=int, help="fix the observation delay (steps)")
    parser.add_argument("--noise", action=argparse.BooleanOptionalAction, default=True,
                        help="observation noise")
    parser.add_argument("--vehicle", help="vehicle.yaml (default: ATMO)")
    parser.add_argument("--randomization", help="randomization.yaml (default: paper ranges)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the episodes (parameters, pushes; default 0)")
    parser.add_argument("--edges", action="store_true",
                        help="also evaluate at the low and high ends of the T_m and latency "
                        "ranges (key 'edges')")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        raise AtmoError("--episodes must be at least 1")

    from atmo_deploy.policy import load_policy
    from atmo_deploy.train.evaluate import EvalSpec, edge_evaluations, evaluate

    policy = load_policy(args.policy)
    vehicle = load_vehicle(args.vehicle)
    ranges = _ranges(args.randomization, vehicle)
    from atmo_deploy.disturbance import parse_model

    parse_model(args.disturbance)  # a bad name fails before anything is loaded
    spec = EvalSpec(episodes=args.episodes, push=args.push, disturbance=args.disturbance,
                    randomize=args.randomize, noise=args.noise, seed=args.seed,
                    motor_time_constant=args.motor_time_constant, delay_steps=args.delay_steps)
    summary = evaluate(policy, vehicle, spec, ranges=ranges).summary
    summary = {**summary, "policy": str(args.policy), "push": args.push,
               "disturbance": args.disturbance,
               "randomize": args.randomize, "noise": args.noise, "seed": args.seed,
               "motor_time_constant": args.motor_time_constant,
               "delay_steps": args.delay_steps}
    if args.edges:
        summary["edges"] = edge_evaluations(policy, vehicle, spec, ranges)
    if args.json:
        print(json.dumps(summary))
        return 0
    for key, value in summary.items():
        if key == "edges":
            for name, edge in value.items():
                print(f"{name:26s} success {edge['success_rate']:.3f}, tilt "
                      f"{edge['touchdown_tilt_deg_mean']}, speed {edge['touchdown_speed_mean']}")
        else:
            print(f"{key:26s} {value:.4f}" if isinstance(value, float) else f"{key:26s} {value}")
    return 0


def _compare(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="atmo-train compare", description="Compare finished runs (e.g. seeds of one "
        "config): final evaluation, minutes to the quality bar, and their spread.")
    parser.add_argument("runs", nargs="+", help="run directories (each with curve.csv and "
                        "policy/policy.json) or recipe output directories (their last "
                        "finished segment)")
    parser.add_argument("--figure", help="write the time-to-quality curves of all runs here "
                        "(PNG)")
    parser.add_argument("--record-in", metavar="BUNDLE",
                        help="also store the comparison in BUNDLE/policy.json "
                        "(training.seed_spread)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)

    from atmo_deploy.train.recipe import STATE_FILE as RECIPE_STATE_FILE
    from atmo_deploy.train.report import compare_runs, record_comparison

    result = compare_runs(args.runs, args.figure)
    if args.record_in:
        record_comparison(args.record_in, result)
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"{'run':24s} {'seed':>4s} {'wall min':>8s} {'to bar min':>10s} "
          f"{'to bar M steps':>14s} {'raw k steps/s':>13s} {'update %':>8s} {'success':>7s} "
          f"{'tilt deg':>8s} {'speed m/s':>9s}")
    for run in result["runs"]:
        name = Path(run["run"]).name
        if (Path(run["run"]).parent / RECIPE_STATE_FILE).exists():
            name = f"{Path(run['run']).parent.name}/{name}"  # a recipe's last finished segment
        never = run["minutes_to_bar"] is None
        to_bar = "never" if never else f"{run['minutes_to_bar']:.1f}"
        steps_to_bar = "never" if never else f"{run['env_steps_to_bar']:.1f}"
        raw = run["raw_env_steps_per_s"]
        raw = "-" if raw is None else f"{raw / 1e3:.1f}"
        share = "-" if run["update_share"] is None else f"{100 * run['update_share']:.0f}"
        print(f"{name:24s} {run['seed']:4d} {run['wall_s'] / 60:8.1f} "
              f"{to_bar:>10s} {steps_to_bar:>14s} {raw:>13s} {share:>8s} "
              f"{run['success_rate']:7.3f} {run['touchdown_tilt_deg_mean']:8.1f} "
              f"{run['touchdown_speed_mean']:9.2f}")
    for key, values in result["spread"].items():
        if key != "met":
            median = ("- (half or more never met the bar)" if values["median"] is None
                      else f"{values['median']:.3f}")
            print(f"{key:24s} median {median}, min {values['min']:.3f}, "
                  f"max {values['max']:.3f}")
    met = result["spread"]["met"]
    print(f"{met['met_bar']} of {met['runs']} runs met the quality bar in a periodic evaluation")
    if args.figure:
        print(f"figure: {args.figure}")
    return 0


def _approach(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="atmo-train approach", description="How policies reach their touchdown tilt: mean "
        "tilt, descent speed and base height before the first wheel contact, by thrust band, "
        "on randomised episodes with pushes (the quality bar's task).")
    parser.add_argument("--policy", action="append", required=True,
                        help="bundle directory, policy.onnx or .pt (repeat to compare)")
    parser.add_argument("--episodes", type=int, default=512)
    parser.add_argument("--window", type=float, default=1.5,
                        help="seconds before the first wheel contact (default 1.5)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the episodes (parameters, pushes; default 0)")
    parser.add_argument("--vehicle", help="vehicle.yaml (default: ATMO)")
    parser.add_argument("--randomization", help="randomization.yaml (default: paper ranges)")
    parser.add_argument("--figure", help="write the profiles here (PNG)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        raise AtmoError("--episodes must be at least 1")
    if not 0.0 < args.window <= 4.0:
        raise AtmoError(f"--window {args.window} s: expected more than 0 and at most 4 s")

    from atmo_deploy.policy import load_policy
    from atmo_deploy.train.approach import approach_profile, approach_table, plot_approach
    from atmo_deploy.train.evaluate import EvalSpec

    vehicle = load_vehicle(args.vehicle)
    ranges = _ranges(args.randomization, vehicle)
    spec = EvalSpec(episodes=args.episodes, seed=args.seed)
    profiles = [approach_profile(load_policy(path), vehicle, spec, ranges, args.window,
                                 name=path) for path in args.policy]
    if args.figure:
        plot_approach(profiles, args.figure)
    if args.json:
        print(json.dumps({"profiles": [p.as_dict() for p in profiles],
                          "figure": args.figure}))
        return 0
    for profile in profiles:
        print("\n".join(approach_table(profile)))
    if args.figure:
        print(f"figure: {args.figure}")
    return 0


def _main(argv: list[str] | None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] == "eval":
        return _eval(args[1:])
    if args and args[0] == "compare":
        return _compare(args[1:])
    if args and args[0] == "approach":
        return _approach(args[1:])
    if args and args[0] == "recipe":
        return _recipe(args[1:])
    if args and args[0] == "sweep":
        from atmo_deploy.scale.train_sweep import sweep

        return sweep(args[1:], compare=_compare)
    return _train(args)


def main(argv: list[str] | None = None) -> int:
    """Entry point of `atmo-train`."""
    # Before torch loads OpenMP (it is imported lazily): spinning OpenMP workers made a PPO
    # minibatch pass 5-10x slower on the shared 2-core machine (770-920 ms against 80-150 ms).
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    return run_cli("atmo-train", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
