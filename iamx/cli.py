"""The `iamx` command line: parse, call, print. Every subcommand's work lives elsewhere."""

from __future__ import annotations

import argparse
import os
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from iamx.learn.config import TrainConfig
    from iamx.learn.final_eval import FinalEval

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2


def _cmd_maps(args: argparse.Namespace) -> int:
    from iamx.envs.maps import STUDY_MAPS, load_map

    names = [*STUDY_MAPS, *args.paths]
    loaded = [load_map(name) for name in names]  # every map first: bad input prints no table
    print("| map | file | H x W | walls | units | nvec | sum(nvec) |")
    print("|---|---|---|---:|---:|---|---:|")
    for name, m in zip(names, loaded, strict=True):
        source = STUDY_MAPS.get(name, name)
        print(
            f"| {m.name} | {source} | {m.height} x {m.width} | {m.num_walls} | {len(m.units)} "
            f"| {m.nvec.tolist()} | {int(m.nvec.sum())} |"
        )
    return EXIT_OK


def _cmd_envs(args: argparse.Namespace) -> int:
    from iamx.envs.census import census, format_hidden, random_return

    if args.episodes < 0:
        raise ValueError(f"--episodes: expected 0 (no play) or more, got {args.episodes}")
    # every env first, so that bad input prints one line and no half table
    found = [census(source, steps=args.steps, seed=args.seed) for source in args.envs]
    played = [
        random_return(source, episodes=args.episodes, seed=args.seed) if args.episodes else None
        for source in args.envs
    ]
    extra = (" masked random return |", "---:|") if args.episodes else ("", "")
    print(
        "| env | action space | mask | solve threshold | hidden (joint) | hidden per component |"
        + extra[0]
    )
    print("|---|---|---|---:|---:|---|" + extra[1])
    for c, r in zip(found, played, strict=True):
        threshold = "–" if c.solve_threshold is None else f"{c.solve_threshold:g}"
        per = "–" if c.discrete else ", ".join(format_hidden(h) for h in c.components)
        ret = "" if r is None else f" {r.mean:.4g} ± {r.std:.3g} |"
        print(
            f"| {c.source} | {c.action_space} | {c.mask_source} | {threshold} "
            f"| {format_hidden(c.joint)} | {per} |{ret}"
        )
    print(
        f"\nhidden: the mean share of the action space the mask forbids over the states of "
        f"{found[0].steps} steps of masked random play (seed {args.seed}); joint = 1 - prod_k "
        "valid_k / n_k, the mask factorising per component (sb3-contrib's flat layout)"
    )
    if args.episodes:
        print(
            f"masked random return: the mean (± std) episodic return of masked uniform random "
            f"play over {played[0].episodes} episodes (seed {args.seed}), the floor of `iamx "
            "report`'s MR retention"
        )
    return EXIT_OK


def _cmd_verify_env(args: argparse.Namespace) -> int:
    from iamx.envs.golden import load_trace, verify_trace

    paths: list[Path] = []
    for p in args.traces:
        p = Path(p)
        found = sorted(p.glob("*.jsonl*")) if p.is_dir() else [p]
        if not found:
            raise ValueError(f"{p}: a folder without trace files (expected .jsonl or .jsonl.gz)")
        paths += found
    total = 0
    for path in paths:
        steps, mismatch = verify_trace(load_trace(path))
        if mismatch is not None:
            print(f"MISMATCH {mismatch}")
            print(f"({total + steps} steps of earlier traces matched before this one)")
            return EXIT_FAIL
        total += steps
    print(
        f"{len(paths)} traces, {total} steps matched (raw observation, reward, done, counters, "
        "stockpile, engine conflicts)"
    )
    return EXIT_OK


def _cmd_bench_env(args: argparse.Namespace) -> int:
    from iamx.bench import bench_env, format_env_results

    for n in args.num_envs:
        _at_least(n, 1, "--num-envs", "games per batch")
    _at_least(args.min_steps, 1, "--min-steps", "environment steps per batch size")
    results = []
    for m in args.map:
        for n in args.num_envs:
            results.append(bench_env(m, n, min_env_steps=args.min_steps))
            print(
                f"  {m} num_envs={n}: {results[-1].steps_per_second:,.0f} env steps/s",
                file=sys.stderr,
            )
    print(format_env_results(results))
    return EXIT_OK


def parse_overrides(pairs: list[str]) -> dict[str, object]:
    """`--set key=value` pairs; values are TOML literals (numbers, true/false, "strings")."""
    import tomllib

    out: dict[str, object] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep:
            raise ValueError(f"--set {pair!r}: expected KEY=VALUE, e.g. --set num_envs=8")
        try:
            out[key.strip()] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            out[key.strip()] = value  # a bare word: a string
    return out


def _read_config_file(path: str) -> dict[str, object]:
    """A run config as plain data: a TOML or JSON object of TrainConfig fields."""
    import json
    import tomllib

    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise ValueError(f"--config {path}: no such file") from None
    except IsADirectoryError:
        raise ValueError(f"--config {path}: a folder, expected a TOML or JSON file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"--config {path}: cannot read it ({e})") from None
    try:
        data = json.loads(text) if path.endswith(".json") else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as e:
        kind = "JSON" if path.endswith(".json") else "TOML (a .json name is read as JSON)"
        raise ValueError(f"{path}: cannot parse it as {kind}: {e}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected an object of config fields")
    return data


GRID_AXES = ("algorithms", "maps", "envs", "seeds")


def _grid_cell(
    path: str, data: dict[str, object], args: argparse.Namespace
) -> tuple[dict[str, object], FinalEval | None]:
    """The config of the one run of grid file `path` that --algo, --env and --seed pick (each
    narrows the grid's runs; together they must leave exactly one), and the grid's final
    evaluation: what `iamx sweep` would do for that cell."""
    from iamx.learn.algorithms import get_algorithm
    from iamx.runner.grid import RunSpec, parse_grid

    grid = parse_grid(data, source=Path(path))
    if args.preset is not None and args.preset != grid.preset:
        raise ValueError(f"--preset {args.preset}: {path} is a grid of preset {grid.preset!r}")
    algo = get_algorithm(args.algo).name if args.algo is not None else None

    def picked(spec: RunSpec) -> bool:
        cfg, label = spec.config, spec.run_id.split("__")[1]
        if args.map is None:
            env_ok = True
        elif args.map.endswith(".xml"):  # the grid holds XML maps as absolute paths
            env_ok = Path(args.map).resolve() == Path(cfg.map)
        else:
            env_ok = args.map in (cfg.map, label)
        return (
            (algo is None or cfg.algo == algo)
            and env_ok
            and (args.seed is None or cfg.seed == args.seed)
        )

    runs = grid.runs()
    chosen = [r for r in runs if picked(r)]
    if len(chosen) != 1:
        example = runs[0].run_id
        a, e, s = example.split("__")
        raise ValueError(
            f"--config {path}: a grid of {len(runs)} runs, and {len(chosen)} of them match; "
            f"pick one with --algo, --env and --seed (run {example} is --algo {a} --env {e} "
            f"--seed {s[1:]})"
        )
    return chosen[0].config.to_dict(), grid.final_eval


def _cmd_train(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from iamx.learn.config import (
        MACHINE_FIELDS,
        PRESETS,
        TrainConfig,
        default_preset,
        fields_for,
        preset_config,
    )
    from iamx.learn.learner import make_learner
    from iamx.learn.stopping import StopOnSignal
    from iamx.provenance import run_metadata
    from iamx.runner.grid import run_id

    overrides = parse_overrides(args.set)
    if "preset" in overrides:  # --set preset=X is --preset X
        named = str(overrides.pop("preset"))
        if args.preset is not None and args.preset != named:
            raise ValueError(f"--preset {args.preset} and --set preset={named}: give one")
        args.preset = named
    if args.map is not None and args.env is not None and args.map != args.env:
        raise ValueError(f"--map {args.map} and --env {args.env}: give one (--map is --env)")
    if args.env is not None:
        args.map = args.env
    base: dict[str, object] = {}
    if args.config:
        base = _read_config_file(args.config)
    grid_cell = any(axis in base for axis in GRID_AXES)
    final_eval = _final_eval_flags(args)
    if grid_cell:  # a grid file: the flags pick its cell, they do not override it
        base, grid_eval = _grid_cell(args.config, base, args)
        final_eval = final_eval or grid_eval
    else:  # a forgotten --algo or --seed would start a 1M-step run of a default nobody chose
        missing = [f for f in ("algo", "seed") if getattr(args, f) is None]
        missing = [f for f in missing if f not in overrides and f not in base]
        if missing:
            raise ValueError(
                f"train needs {' and '.join('--' + f for f in missing)} (e.g. --algo on-piam "
                "--seed 1; algorithms: on-piam, off-piam, co-iam, penalty-R, none, and the "
                "value-based dqn-mask, dqn-mask-select, dqn-mask-floor, dqn-mask-elim, "
                "dqn-penalty-R, dqn-none), or a "
                f"--config that sets {' and '.join(missing)}"
            )
    _threads(args.threads)
    for flag, key in (
        ("algo", "algo"),
        ("map", "map"),
        ("seed", "seed"),
        ("steps", "total_steps"),
        ("device", "device"),
        ("threads", "torch_threads"),
        ("channels_last", "channels_last"),
    ):
        if getattr(args, flag) is not None and not (grid_cell and flag in ("algo", "map", "seed")):
            overrides[key] = getattr(args, flag)
    # How it computes, asked for by a flag, --set or the config (a grid cell's config holds
    # every field: only values other than the defaults were asked for there)
    asked = {
        k
        for k in MACHINE_FIELDS
        if k in overrides or (k in base and not (grid_cell and not base[k]))
    }
    file_preset = base.pop("preset", None)
    preset = args.preset or file_preset
    if preset is None:  # an env iamx has measured trains at its settings, all else at paper
        env = str(overrides.get("map", base.get("map", TrainConfig.map)))
        algo = str(overrides.get("algo", base.get("algo", TrainConfig.algo)))
        preset = default_preset(env)
        if preset != "paper":
            print(
                f"{env}: preset {preset!r}, iamx's settings measured on this env "
                f"({', '.join(f'{k}={v}' for k, v in fields_for(algo, PRESETS[preset]).items())}"
                "); --preset "
                "paper trains at the study's protocol",
                file=sys.stderr,
            )
    cfg = preset_config(str(preset), **{**base, **overrides})
    if args.out is None:
        args.out = str(Path("runs") / run_id(cfg.algo, cfg.map, cfg.seed))
    cfg = _machine_fields(cfg, Path(args.out), asked)

    def progress(step: int, total: int, recent: float | None, sps: float) -> None:
        bar.n = step
        bar.set_postfix(
            {"sps": f"{sps:,.0f}", "return": "-" if recent is None else f"{recent:.1f}"}
        )

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: a file, expected a run directory (new or existing)")
    trainer = make_learner(cfg, out, metadata=run_metadata(), progress=progress)
    # the bar appears once the run has been set up: a refused env or config prints one line
    bar = tqdm(
        total=cfg.num_updates * cfg.batch_size,
        unit="step",
        unit_scale=True,
        desc=f"{cfg.algo} {trainer.desc.name} s{cfg.seed}",
        disable=args.quiet,
        dynamic_ncols=True,
    )
    bar.n = trainer.global_step
    try:
        with StopOnSignal() as stop:
            result = trainer.run(stop=stop)
    finally:
        bar.close()
    stopped_by = None if stop.signum is None else signal.Signals(stop.signum).name
    if stopped_by is not None and result["status"] == "stopped":
        print(
            f"{args.out}: stopped by {stopped_by} at step {result['global_step']} (update "
            f"{result['updates']}), checkpoint written; run the same command to resume"
        )
        return 128 + stop.signum  # the shell's convention for "ended by this signal"
    if result["status"] == "already done":
        print(f"{args.out}: already trained ({result['global_step']} steps); nothing to do")
    else:
        resumed, extended = result.get("resumed_from"), result.get("extended_from")
        note = f" (resumed from step {resumed})" if resumed is not None else ""
        if extended is not None:
            note = (
                f" (a finished run of {extended:,} steps, extended to total_steps "
                f"{cfg.total_steps:,}; its learning rate now anneals to that total)"
            )
        print(
            f"{args.out}: trained {result['global_step']} steps, {result['updates']} updates{note}"
        )
    if final_eval is not None and stopped_by is not None:  # it came during the last update
        print(
            f"{args.out}: stopped by {stopped_by} before its final evaluation; run again to play it"
        )
        return 128 + stop.signum
    if final_eval is not None:
        from iamx.learn.evaluate import run_final_evals

        results = run_final_evals(out, final_eval)
        for res in results:
            print(f"{args.out}: final evaluation, {res.text()}")
        if not results:
            print(f"{args.out}: final evaluation already recorded ({', '.join(final_eval.modes)})")
    from iamx.learn.evaluate import compact_finished_log

    compact_finished_log(out)  # done: its log need no longer survive a kill message by message
    return EXIT_OK


def _machine_fields(cfg: TrainConfig, out: Path, asked: set[str]) -> TrainConfig:
    """`cfg` with the torch threads and memory layout this run computes with.

    A run with a checkpoint resumes with those it was checkpointed with, whatever is asked:
    both change the last bits of the sums, so only they continue it exactly as if it had
    never stopped (and the checkpoint refuses any other config). Any other run gets what was
    asked (`asked`: the MACHINE_FIELDS a flag, --set or the config gave), else one thread: the
    networks are small, and a second thread cost more than it saved, most of all on a busy
    machine."""
    import json

    from iamx.learn.config import MACHINE_FIELDS
    from iamx.learn.final_eval import LATEST_CHECKPOINT

    saved: dict[str, object] = {}
    if (out / LATEST_CHECKPOINT).exists():
        try:
            loaded = json.loads((out / "config.json").read_text())
            saved = loaded if isinstance(loaded, dict) else {}
        except (OSError, ValueError):
            pass  # the trainer reports an unreadable config.json
    chosen: dict[str, object] = {}
    for name in MACHINE_FIELDS:
        now = getattr(cfg, name)
        if name in saved and type(saved[name]) is type(now):
            if name in asked and saved[name] != now:
                print(
                    f"{out}: resumes with {name}={saved[name]}, as checkpointed ({name}={now} "
                    "applies to new runs)",
                    file=sys.stderr,
                )
            chosen[name] = saved[name]
        elif name == "torch_threads" and name not in asked:
            chosen[name] = 1
    return cfg.replace(**chosen)


def _final_eval_flags(args: argparse.Namespace) -> FinalEval | None:
    """--final-eval N [--final-eval-modes M,...] as a FinalEval (None without --final-eval)."""
    from iamx.learn.final_eval import FINAL_EVAL_MODES, FinalEval

    if args.final_eval is None:
        if args.final_eval_modes is not None:
            raise ValueError("--final-eval-modes needs --final-eval EPISODES")
        return None
    try:
        return FinalEval(args.final_eval, args.final_eval_modes or FINAL_EVAL_MODES)
    except ValueError as e:
        raise ValueError(f"--final-eval: {e}") from None


def _cmd_sweep(args: argparse.Namespace) -> int:
    from iamx.runner.sweep import SweepOptions, sweep_main

    overrides = parse_overrides(args.set)
    if args.device is not None:
        if overrides.get("device", args.device) != args.device:
            raise ValueError(
                f"--device {args.device} and --set device={overrides['device']}: give one"
            )
        overrides["device"] = args.device
    options = SweepOptions(
        results=Path(args.results) if args.results else None,
        jobs=args.jobs,
        threads=_threads(args.threads),
        train=overrides,
        channels_last=args.channels_last,
        retries=args.retries,
        force=args.force,
        executor=args.executor,
        address=args.address,
        cpus_per_run=args.cpus_per_run,
        gpus_per_run=args.gpus_per_run,
        dry_run=args.dry_run,
        only=tuple(p for arg in args.only or () for p in arg.split(",") if p),
        status_every=args.status_every,
        # a number, or the word as given: SweepOptions.validate refuses what is neither
        lockstep=int(args.lockstep) if args.lockstep.lstrip("-").isdigit() else args.lockstep,
    )
    return sweep_main(args.grid, options)


def _cmd_summary(args: argparse.Namespace) -> int:
    import json

    from iamx.report.build import summarize_run
    from iamx.report.metrics import summary_json, summary_text

    metrics = summarize_run(args.run_dir, paper_compat=args.paper_compat)
    path = Path(args.run_dir)
    run_dir = path if path.is_dir() else path.parent
    done = _done_step(run_dir)
    if args.json:
        state = "done" if done is not None else "stopped" if metrics.complete else "in progress"
        print(json.dumps({**summary_json(metrics), "state": state}, indent=2))
        return EXIT_OK
    lines = summary_text(metrics).split("\n")
    status = _status_line(run_dir, metrics, done)
    at = next((i for i, line in enumerate(lines) if line.startswith("  steps ")), None)
    if at is None:
        lines.insert(min(2, len(lines)), status)
    else:
        lines[at] = status
    print("\n".join(lines))
    return EXIT_OK


def _done_step(run_dir: Path) -> int | None:
    """The step a finished run's done.json names (None: no done.json, the run is not done)."""
    import json

    from iamx.learn.final_eval import DONE_MARKER

    try:
        return int(json.loads((run_dir / DONE_MARKER).read_text())["global_step"])
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{run_dir / DONE_MARKER}: unreadable ({e})") from None


def _status_line(run_dir: Path, m: Any, done: int | None) -> str:
    """How far the run trained, in words: "complete" only for a run with done.json, which the
    trainer writes last; a run stopped by a signal closes its log cleanly without one."""
    import json

    from iamx.report.metrics import gap_text

    total = m.total_steps
    if done is not None:
        text = f"  trained {done:,} steps of {total:,}, complete"
        if done > total:  # training ends at the first whole update at or past the total
            batch = ""
            try:
                cfg = json.loads((run_dir / "config.json").read_text())
                batch = f" of {int(cfg['num_envs']) * int(cfg['num_steps']):,} steps"
            except (OSError, ValueError, KeyError, TypeError):
                pass
            text = (
                f"  trained {done:,} steps ({total:,} asked; it trains whole updates{batch}), "
                "complete"
            )
        if not m.complete:
            text += f", but its log is partial: {m.error}"
    else:
        at = f"step {m.steps:,} of {total:,} ({100 * m.steps / total:.1f}%)"
        if m.complete:
            text = (
                f"  stopped at {at}, not finished (no done.json): its train command, run "
                "again, resumes it"
            )
        else:
            text = f"  at {at}: in progress, or ended without closing its log ({m.error})"
    if m.missing_updates:
        text += f"; {gap_text(m.missing_updates)}"
    return text


def _cmd_eval(args: argparse.Namespace) -> int:
    from iamx.envs.description import is_microrts_source
    from iamx.learn.algorithms import get_algorithm
    from iamx.learn.evaluate import evaluate_run
    from iamx.learn.learner import run_config
    from iamx.learn.ppo import RUN_LOG

    run_dir = Path(args.run_dir)
    if not run_dir.is_dir():
        what = "a file" if run_dir.exists() else "no such run directory"
        raise ValueError(f"{run_dir}: {what}, expected a run folder (with run.mcap or a policy)")
    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    _threads(args.threads)
    if not 0 <= args.seed < 2**32:
        raise ValueError(f"--seed must lie in [0, 2**32), got {args.seed}")
    if args.video and Path(args.video).is_dir():
        raise ValueError(f"--video {args.video}: a folder, expected a .gif file name")
    if args.record and not (run_dir / RUN_LOG).exists():
        raise ValueError(f"{run_dir}: no {RUN_LOG} to record in (without --record it only plays)")
    if args.record:  # refused before any game is played, not at the append after them
        from iamx.runlog import check_appendable

        check_appendable(run_dir / RUN_LOG)
    if args.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise ValueError("--device cuda: torch sees no CUDA device here (--device cpu plays)")
    kinds = [True] if args.mask_removed else [False, True]
    saved = run_config(run_dir)
    if args.video and saved and "map" in saved and not is_microrts_source(str(saved["map"])):
        # refused before any game is played (evaluate_run would refuse only at the pass that
        # films, after the masked pass)
        raise ValueError(f"--video: only μRTS runs render; {saved['map']} does not")
    if saved and len(kinds) == 2 and not get_algorithm(str(saved["algo"])).sample_masked:
        # penalty-R and none never sample masked: their one policy is the unmasked one
        print(f"{saved['algo']} plays without a mask: one unmasked pass", file=sys.stderr)
        kinds = [True]
    for mask_removed in kinds:
        result = evaluate_run(
            args.run_dir,
            episodes=args.episodes,
            mask_removed=mask_removed,
            deterministic=args.greedy,
            checkpoint=args.checkpoint,
            seed=args.seed,
            video=args.video if mask_removed == kinds[-1] else None,
            record=args.record,
            threads=args.threads,
            device=args.device,
        )
        print(result.text())
    if args.record:  # the log may be a committed file: say that it changed
        print(f"recorded in {run_dir / RUN_LOG}", file=sys.stderr)
    if args.video:
        print(f"wrote {args.video}")
    return EXIT_OK


def _cmd_report(args: argparse.Namespace) -> int:
    import shlex

    from iamx.report import build_report
    from iamx.report.build import check_output_dir, check_output_file, read_notes
    from iamx.report.metrics import ReportError
    from iamx.report.retention import check_floor

    # Checked here too so that the message names the flag; build_report checks the folders.
    check_floor(args.retention_floor)
    if args.out is not None:
        check_output_file(args.out, "--out")
    if args.plots is not None:
        check_output_dir(args.plots, "--plots")
    notes = None
    if args.notes is not None:  # read once, here, so that its errors name the flag
        if args.format != "md":
            raise ReportError("--notes goes into the markdown report; --format csv has none")
        notes = read_notes(args.notes, "--notes")
    reference = None
    if args.reference is not None:  # read whole before any log: a bad file costs no report
        from iamx.report.reference import read_reference

        reference = read_reference(args.reference)
    text = build_report(
        args.results_dirs,
        out_md=args.out,
        plots_dir=args.plots,
        paper_compat=args.paper_compat,
        fmt=args.format,
        require_runs=True,
        normalize=args.normalize,
        command=shlex.join(["iamx", *args.argv]),
        notes=notes,
        reference=reference,
        prefer=args.prefer,
        finished_only=args.finished_only,
        retention_floor=args.retention_floor,
    )
    if args.out is None:
        print(text, end="")  # the text ends with a newline: stdout gets what --out would
    else:
        print(f"wrote {args.out}")
    return EXIT_OK


def _compare_warning(message: str) -> None:
    print(f"iamx compare: warning: {message}", file=sys.stderr)


def _cmd_compare(args: argparse.Namespace) -> int:
    from iamx.report.build import check_output_file, check_results_dirs, load_results
    from iamx.report.compare import compare_markdown
    from iamx.report.files import write_text_atomic
    from iamx.report.metrics import ReportError

    if len(args.results_dirs) < 2:
        raise ReportError(
            f"compare needs at least two results folders, got {len(args.results_dirs)} "
            "(the first is the baseline)"
        )
    if args.out is not None:
        check_output_file(args.out, "--out")
    # The folders of a comparison hold the same runs, so their run ids may repeat.
    folders = check_results_dirs(args.results_dirs, require_runs=True, unique_run_ids=False)
    groups = []
    for label, folder in folders:
        # require_runs: a side of nothing compares nothing
        loaded = load_results(
            folder, paper_compat=args.paper_compat, on_warning=_compare_warning, require_runs=True
        )
        groups.append((label, [r.metrics for r in loaded.runs]))
    text = compare_markdown(groups)
    if args.out is None:
        print(text, end="")
    else:
        write_text_atomic(args.out, text)
        print(f"wrote {args.out}")
    return EXIT_OK


def _cmd_verify_gradients(args: argparse.Namespace) -> int:
    from iamx.learn.theorem import run_verify_gradients

    return run_verify_gradients(args)


def _cmd_bench_train(args: argparse.Namespace) -> int:
    from iamx.bench import bench_train, format_train_results

    _threads(args.threads)
    _at_least(args.updates, 1, "--updates", "timed updates")
    _at_least(args.e2e_updates, 0, "--e2e-updates", "updates timed end to end (0: skip)")
    results = []
    for m in args.map:
        for algo in args.algo:  # PPO's and a value-based learner in one table
            for preset in args.preset:
                for layout in args.layout:  # side by side, one after the other
                    r = bench_train(
                        m,
                        preset,
                        threads=args.threads,
                        updates=args.updates,
                        algo=algo,
                        e2e_updates=args.e2e_updates,
                        layout=layout,
                        device=args.device,
                    )
                    results.append(r)
                    e2e = r.e2e_steps_per_second
                    e2e_text = "" if e2e is None else f", {e2e:,.0f} end to end"
                    print(
                        f"  {m} {algo} {preset} {layout}: {r.steps_per_second:,.0f} "
                        f"steps/s{e2e_text}",
                        file=sys.stderr,
                    )
    print(format_train_results(results))
    return EXIT_OK


class _HelpFormatter(argparse.HelpFormatter):
    """Every option's default in its help: "(default: X)" appended where the help does not
    already say it in words (a default that depends on other flags is spelled out there).
    Switches (off unless given) and options without a value are left as they are."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        default = action.default
        if (
            "default" in text
            or not action.option_strings
            or action.nargs == 0  # a switch
            or default is None
            or default is argparse.SUPPRESS
            or default == []  # a repeatable option given no times
        ):
            return action.help
        return f"{text} (default: %(default)s)"


def _at_least(value: int, low: int, flag: str, what: str) -> None:
    """A count checked before any work: one line and exit 2 below `low`."""
    if value < low:
        raise ValueError(f"{flag} {value}: expected at least {low} {what}")


def _cmd_bench_none(args: argparse.Namespace) -> int:
    raise ValueError("bench: say what to measure: env or train (iamx bench WHAT --help)")


def _threads(value: int | None, flag: str = "--threads") -> int | None:
    """A --threads value checked: a positive count (one line and exit 2 otherwise)."""
    if value is not None and value < 1:
        raise ValueError(f"{flag} {value}: expected a positive number of torch threads, e.g. 1")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="iamx", description="Invalid action masking experiments on native μRTS mining."
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def add(
        name: str, fn: Callable[[argparse.Namespace], int], help: str
    ) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help, description=help, formatter_class=_HelpFormatter)
        p.set_defaults(fn=fn)
        return p

    p = add("maps", _cmd_maps, "list the study maps (and any map files given) with sizes and nvec")
    p.add_argument("paths", nargs="*", help="extra μRTS XML map files to describe")

    p = add(
        "envs",
        _cmd_envs,
        "per environment: its action space, mask convention, solve threshold and hidden "
        "fraction (the mean share of the action space the mask forbids under masked random play)",
    )
    p.add_argument(
        "envs", nargs="+", metavar="ENV", help="study maps, μRTS XML files, gymnasium ids"
    )
    p.add_argument("--steps", type=int, default=4096, help="steps of masked random play")
    p.add_argument(
        "--episodes",
        type=int,
        default=1000,
        help="episodes of masked random play whose mean return is printed (the floor of `iamx "
        "report`'s MR retention; 0: none, the census alone)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the play and of the games")

    p = add("verify-env", _cmd_verify_env, "replay reference traces and compare every step")
    p.add_argument("traces", nargs="+", help="trace files (.jsonl / .jsonl.gz) or folders of them")

    p = add("train", _cmd_train, "train one run (resumes from its checkpoint if there is one)")
    p.add_argument(
        "--algo",
        help="on-piam, off-piam, co-iam, penalty-R (e.g. penalty-0.01), none; the value-based "
        "dqn-mask, dqn-mask-select, dqn-mask-floor, dqn-mask-elim, dqn-penalty-R, dqn-none; or "
        "the reference sb3-maskable-ppo (docs/algorithms.md) (no default: required unless "
        "--config sets it)",
    )
    p.add_argument(
        "--env",
        metavar="ENV",
        help="a study map (4x4, 10x10, 16x16, 24x24), a μRTS XML map file, a gymnasium id "
        "(Taxi-v4) or module:EnvId (the module registers it); its mask is detected at the "
        "first reset (default: 4x4, or the config's)",
    )
    p.add_argument("--map", help=argparse.SUPPRESS)  # the older name of --env
    p.add_argument(
        "--seed",
        type=int,
        help="the run's seed (no default: required unless --config sets it)",
    )
    p.add_argument(
        "--steps",
        type=int,
        help="total training steps (default: the preset's; paper: 1000000)",
    )
    p.add_argument(
        "--preset",
        help="paper (the study's protocol), fast, or taxi (settings measured on Taxi-v4) "
        "(default: taxi for Taxi-v4, paper for everything else)",
    )
    p.add_argument(
        "--config",
        help="a TOML/JSON file of config fields (flags override it), or a grid file: then "
        "--algo, --env and --seed pick the one run of it to train, as iamx sweep would "
        "(default: none)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override any config field, e.g. --set mr_interval=5 (repeatable; default: none)",
    )
    p.add_argument(
        "--device", choices=["cpu", "cuda"], help="where it trains (default: cpu, or the config's)"
    )
    p.add_argument(
        "--threads",
        type=int,
        metavar="N",
        help="torch threads (default: 1, fastest for networks this small, above all on a busy "
        "machine; a run with a checkpoint keeps the count it was checkpointed with)",
    )
    p.add_argument(
        "--channels-last",
        action="store_true",
        default=None,
        help="the channels-last memory layout (faster convolutions on large maps; iamx bench "
        "train --layout measures it); default: off, and a run with a checkpoint keeps its own",
    )
    p.add_argument(
        "--out",
        help="run directory (run.mcap, checkpoints/); default runs/ALGO__ENV__sSEED, the id a "
        "sweep gives the run",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--final-eval",
        type=int,
        metavar="EPISODES",
        help="once trained, play the final policy with the mask removed for EPISODES games per "
        "mode and record it in the run's log (as iamx eval --mask-removed --record; skipped if "
        "the log has it; default: no final evaluation)",
    )
    p.add_argument(
        "--final-eval-modes",
        metavar="MODES",
        help="with --final-eval: sampled, greedy or sampled,greedy (default: sampled,greedy)",
    )

    p = add("sweep", _cmd_sweep, "train every run of a grid file, resumably (local or Ray)")
    p.add_argument("grid", help="grid file (TOML), e.g. experiments/paper.toml")
    p.add_argument(
        "--out", dest="results", metavar="DIR", help="results folder (default: results/<grid name>)"
    )
    p.add_argument("--results", dest="results", help=argparse.SUPPRESS)  # the older name
    p.add_argument(
        "--jobs", type=int, help="runs at once (default: the cores; ray: what the cluster fits)"
    )
    p.add_argument(
        "--threads",
        type=int,
        metavar="N",
        help="torch threads per run (local; default: 1, fastest for networks this small); a run "
        "with a checkpoint keeps the count it was checkpointed with",
    )
    p.add_argument(
        "--device",
        choices=["cpu", "cuda"],
        help="where every run trains, as --set device=... (default: cpu, or the grid's)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="set a config field for every run, as the grid's [train] table does, e.g. --set "
        "mr_interval=5 (repeatable; default: none); a run already trained otherwise is refused "
        "as for an edited grid",
    )
    p.add_argument(
        "--channels-last",
        action="store_true",
        help="train new runs with the channels-last memory layout (faster convolutions on large "
        "maps; iamx bench train --layout measures it); default: off, and a run with a checkpoint "
        "keeps its own",
    )
    p.add_argument("--retries", type=int, default=1, help="extra attempts for a failed run")
    p.add_argument(
        "--force", action="store_true", help="retrain existing runs whose config changed"
    )
    p.add_argument(
        "--executor", choices=["local", "ray"], default="local", help="where the runs execute"
    )
    p.add_argument("--address", help="Ray cluster HOST:PORT (default: a local Ray instance)")
    p.add_argument(
        "--cpus-per-run", type=float, help="Ray CPUs (and torch threads) per run (default 1)"
    )
    p.add_argument("--gpus-per-run", type=float, help="Ray GPUs per run (default 0)")
    p.add_argument("--dry-run", action="store_true", help="list the runs and their state")
    p.add_argument(
        "--status-every",
        type=float,
        default=600.0,
        metavar="SECONDS",
        help="without a terminal (nohup, CI, a cluster job): print every running run's step, "
        "speed, return and time left every SECONDS (0: only a line per run that ends)",
    )
    p.add_argument(
        "--lockstep",
        default="auto",
        metavar="auto|0|N",
        help="train up to N runs of one environment with same-shaped networks (seeds and "
        "variants of a map) in one process, one batched policy forward for their rollouts; "
        "each keeps its own RNG, log, checkpoints and folder, but a run in a group parts from "
        "the same run trained alone in its last bits (its first update agrees within float "
        "tolerance). auto (the default): only where it was measured faster, on the CPU for μRTS "
        "runs of a preset other than paper when more runs than --jobs are to train and no run "
        "of the folder trained alone (N = runs / jobs, at most 8); never for paper or --executor "
        "ray. 0: one process per run. The start line says what was chosen and why "
        "(docs/sweeps.md)",
    )
    p.add_argument(
        "--only",
        action="append",
        metavar="PATTERNS",
        help="act only on the runs whose id matches one of these comma-separated globs, e.g. "
        "'*__s1,*__s2' or 'co-iam__*' (repeatable); the others are left as they are (default: "
        "every run)",
    )
    p.epilog = (
        "Run the same command again to resume: done runs are skipped, interrupted ones continue "
        "from their checkpoints, failed ones are retried. Exit status: 0 all runs done, 1 some "
        "failed, 2 refused (bad grid, changed configs, results locked), 130 interrupted."
    )

    p = add(
        "summary",
        _cmd_summary,
        "a run's Table 2 metrics (training and MR episodes) and the iamx eval results kept",
    )
    p.add_argument("run_dir", help="a run folder (holding run.mcap), or its run.mcap")
    p.add_argument("--json", action="store_true", help="print a JSON object")
    p.add_argument(
        "--paper-compat",
        action="store_true",
        help="compute the metrics with the quirks of the study's own analysis, see iamx report "
        "--help",
    )

    p = add("eval", _cmd_eval, "play a trained run's policy, with and/or without its mask")
    p.add_argument("run_dir", metavar="RUN", help="a run folder")
    p.add_argument(
        "--mask-removed",
        action="store_true",
        help="only the policy with its mask removed (default: both masked and mask removed)",
    )
    p.add_argument(
        "--greedy",
        action="store_true",
        help="play each action component's most likely choice (default: sampled, as trained)",
    )
    p.add_argument("--deterministic", dest="greedy", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--episodes", type=int, default=10, metavar="N", help="games to play per kind")
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        metavar="N",
        help="torch threads (1 is fastest for networks this small, above all on a busy machine)",
    )
    p.add_argument("--device", choices=["cpu", "cuda"], default="cpu", help="where it plays")
    p.add_argument("--seed", type=int, default=0, help="sampling seed")
    p.add_argument(
        "--checkpoint", help="a checkpoint file (default: the run's final policy, else latest)"
    )
    p.add_argument(
        "--video",
        metavar="F.gif",
        help="write one mask-removed (or the last kind's) game as a GIF (default: none)",
    )
    p.add_argument(
        "--record",
        action="store_true",
        help="append the results to the run's log (run.mcap), where iamx summary and iamx "
        "report read them (default: only play, so a committed log stays untouched)",
    )
    p.add_argument("--no-record", action="store_true", help=argparse.SUPPRESS)  # the old default

    p = add(
        "report",
        _cmd_report,
        "Table 2, IQM per map and learning curves of one or more results folders",
    )
    p.add_argument(
        "results_dirs",
        nargs="+",
        metavar="RESULTS",
        help="results folders (run folders with a run.mcap each); several make one report with "
        "one Table 2 over all their maps (a run id in two, e.g. a folder and its rerun, is "
        "taken once: see --prefer)",
    )
    p.add_argument("--out", help="write the report to this file (default: print it)")
    p.add_argument("--plots", help="folder for the PNG plots (default: beside --out)")
    p.add_argument(
        "--notes",
        metavar="FILE",
        help="a markdown file of your own reading of the tables, included under Notes after "
        "the figures (its headings nested under it; the report's command line names it); keep "
        "it beside --out so that its links still work",
    )
    p.add_argument(
        "--reference",
        metavar="FILE",
        help="published values to set beside iamx's, with the difference (a TOML or CSV file, "
        "e.g. experiments/references/hou2023.toml, the study's Table 2; its opening comment "
        "gives the format); in --format csv, columns ref_<metric>",
    )
    p.add_argument(
        "--prefer",
        metavar="FOLDER",
        action="append",
        default=[],
        help="for a run id in several results folders, take this folder's copy (repeat for an "
        "order; default: the copy with the run's final policy.pt, else the later folder)",
    )
    p.add_argument(
        "--format",
        choices=["md", "csv"],
        default="md",
        help="md: the report; csv: one row per run and episode kind (over several folders, a "
        "first column names each run's folder)",
    )
    p.add_argument(
        "--normalize",
        choices=["none", "threshold"],
        default="none",
        help="threshold: also an IQM pooled over environments, each run's return divided by "
        "its env's solve threshold (default: IQM per environment only, raw returns)",
    )
    p.add_argument(
        "--finished-only",
        action="store_true",
        help="leave out of the tables and figures every run not trained to its last step (still "
        "training, stopped before it, or cut off), listing them as pending (default: use them, "
        "marked partial)",
    )
    p.add_argument(
        "--retention-floor",
        default="random",
        metavar="{random,worst}",
        help="the floor MR retention, (MR - floor) / (trained - floor), is measured above. "
        "random: each environment's mean return under masked uniform random play (1000 "
        "episodes, seed 0, what `iamx envs ENV` prints), so 0 is no better than random play "
        "and a run's retention depends on its environment alone; worst: 0, or the lowest "
        "return of any run of the domain in the report, which moves with the runs reported "
        "(default: random)",
    )
    p.add_argument(
        "--paper-compat",
        action="store_true",
        help="reproduce the quirks of the study's own analysis: t_solve = 0 when never "
        "solved, MR rows reuse the training t_first, one MR episode per update leaks "
        "into the training curve",
    )

    p = add(
        "compare",
        _cmd_compare,
        "results folders side by side (e.g. a fast sweep against its paper twin)",
    )
    p.add_argument("results_dirs", nargs="+", help="two or more; the first is the baseline")
    p.add_argument("--out", help="write the markdown here (default: print it)")
    p.add_argument("--paper-compat", action="store_true", help="as for report")

    p = add(
        "verify-gradients",
        _cmd_verify_gradients,
        "check Theorem 1 (g_mask - g_naive = residual) with autograd on every study map",
    )
    # Plain strings, checked by run_verify_gradients: building the parser must not import torch.
    p.add_argument("--maps", nargs="+", help="maps as HxW (default: the four study maps)")
    p.add_argument("--seed", type=int, default=1, help="seed")
    p.add_argument("--tol", type=float, default=1e-9, help="relative tolerance")
    p.add_argument("--batch-size", type=int, default=16, help="samples per map")
    p.add_argument(
        "--form", default="logit", help="how g_mask applies the mask: logit, action or action-paper"
    )
    p.add_argument(
        "--omit-residual",
        action="store_true",
        help="leave out the correction term (demonstrates that the check fails without it)",
    )

    bench = add(
        "bench",
        _cmd_bench_none,
        "benchmarks (measured, not asserted)",
    )
    bench_sub = bench.add_subparsers(dest="bench_command", metavar="WHAT")
    p = bench_sub.add_parser(
        "env", help="environment steps/s under masked random play", formatter_class=_HelpFormatter
    )
    p.set_defaults(fn=_cmd_bench_env)
    p.add_argument("--map", nargs="+", default=["10x10"], help="study map names or map files")
    p.add_argument(
        "--num-envs", nargs="+", type=int, default=[1, 256, 4096], help="games per batch to time"
    )
    p.add_argument(
        "--min-steps",
        type=int,
        default=200_000,
        help="environment steps to time per batch size (default 200000)",
    )
    p = bench_sub.add_parser(
        "train",
        help="training steps/s by phase, and the compute floor",
        formatter_class=_HelpFormatter,
    )
    p.set_defaults(fn=_cmd_bench_train)
    p.add_argument(
        "--map", "--env", nargs="+", default=["10x10"], help="study maps, map files or env ids"
    )
    p.add_argument("--preset", nargs="+", default=["paper"], help="presets to time")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: one core)")
    p.add_argument("--updates", type=int, default=2, help="timed updates, after one warm-up")
    p.add_argument(
        "--algo",
        nargs="+",
        default=["on-piam"],
        help="the algorithms it trains, one row each: PPO variants and value-based ones side by "
        "side, e.g. --algo on-piam dqn-mask (default on-piam)",
    )
    p.add_argument(
        "--layout",
        nargs="+",
        choices=["nchw", "channels-last"],  # iamx.bench.LAYOUTS (not imported: it loads the game)
        default=["nchw"],
        help="the networks' memory layout (TrainConfig.channels_last); give both to compare "
        "them side by side (default nchw)",
    )
    p.add_argument(
        "--device",
        choices=["cpu", "cuda"],
        default="cpu",
        help="where the networks and the update run (TrainConfig.device); the games stay on "
        "the CPU",
    )
    p.add_argument(
        "--e2e-updates",
        type=int,
        default=40,
        help="also time `iamx train` from outside over this many updates, start-up and "
        "checkpoints included: the figure to plan grids by (default 40; 0: skip)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    args.argv = argv  # `iamx report` writes its own command line into the report
    if args.version:
        from iamx import __version__

        print(f"iamx {__version__}")
        return EXIT_OK
    if not getattr(args, "fn", None):
        parser.print_help()
        return EXIT_USAGE
    from iamx.envs.maps import MapError
    from iamx.learn.checkpoint import CheckpointError
    from iamx.report.metrics import ReportError
    from iamx.runlog import RunLogError

    try:
        return args.fn(args)
    except (MapError, RunLogError, CheckpointError, ReportError) as e:
        print(f"iamx: {e}", file=sys.stderr)
        return EXIT_USAGE
    except ValueError as e:  # user input rejected with a message that says what was expected
        print(f"iamx: {e}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:  # `iamx summary RUN | head`: the reader left, nothing went wrong
        # Point stdout at devnull so the interpreter's final flush does not raise again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
