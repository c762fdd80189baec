"""The `iamx` command line: parse, call, print. Every subcommand's work lives elsewhere."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2


def _cmd_maps(args: argparse.Namespace) -> int:
    from iamx.envs.maps import STUDY_MAPS, load_map

    print("| map | file | H x W | walls | units | nvec | sum(nvec) |")
    print("|---|---|---|---:|---:|---|---:|")
    for name in [*STUDY_MAPS, *args.paths]:
        m = load_map(name)
        source = STUDY_MAPS.get(name, name)
        print(
            f"| {m.name} | {source} | {m.height} x {m.width} | {m.num_walls} | {len(m.units)} "
            f"| {m.nvec.tolist()} | {int(m.nvec.sum())} |"
        )
    return EXIT_OK


def _cmd_verify_env(args: argparse.Namespace) -> int:
    from iamx.envs.golden import load_trace, verify_trace

    paths: list[Path] = []
    for p in args.traces:
        p = Path(p)
        paths += sorted(p.glob("*.jsonl*")) if p.is_dir() else [p]
    if not paths:
        print("iamx verify-env: no trace files given (expected .jsonl or .jsonl.gz files)")
        return EXIT_USAGE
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="iamx", description="Invalid action masking experiments on native μRTS mining."
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def add(
        name: str, fn: Callable[[argparse.Namespace], int], help: str
    ) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help, description=help)
        p.set_defaults(fn=fn)
        return p

    p = add("maps", _cmd_maps, "list the study maps (and any map files given) with sizes and nvec")
    p.add_argument("paths", nargs="*", help="extra μRTS XML map files to describe")

    p = add("verify-env", _cmd_verify_env, "replay reference traces and compare every step")
    p.add_argument("traces", nargs="+", help="trace files (.jsonl / .jsonl.gz) or folders of them")

    bench = add(
        "bench",
        lambda a: (parser.parse_args(["bench", "-h"]), EXIT_USAGE)[1],
        "benchmarks (measured, not asserted)",
    )
    bench_sub = bench.add_subparsers(dest="bench_command", metavar="WHAT")
    p = bench_sub.add_parser("env", help="environment steps/s under masked random play")
    p.set_defaults(fn=_cmd_bench_env)
    p.add_argument("--map", nargs="+", default=["10x10"], help="study map names or map files")
    p.add_argument("--num-envs", nargs="+", type=int, default=[1, 256, 4096])
    p.add_argument(
        "--min-steps",
        type=int,
        default=200_000,
        help="environment steps to time per batch size (default 200000)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        from iamx import __version__

        print(f"iamx {__version__}")
        return EXIT_OK
    if not getattr(args, "fn", None):
        parser.print_help()
        return EXIT_USAGE
    from iamx.envs.maps import MapError

    try:
        return args.fn(args)
    except MapError as e:
        print(f"iamx: {e}", file=sys.stderr)
        return EXIT_USAGE
    except ValueError as e:  # user input rejected with a message that says what was expected
        print(f"iamx: {e}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
