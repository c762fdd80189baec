"""experiments/benchmark.sh: the benchmark's one list of grids, the sweeps it hands them to
(`--runs`, here with a stand-in for iamx that records its arguments) and its refusals."""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "experiments" / "benchmark.sh"


def _script(*args: str, iamx: Path | None = None) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    if iamx is not None:
        env["IAMX"] = str(iamx)
    return subprocess.run(
        ["bash", str(SCRIPT), *args], capture_output=True, text=True, env=env, timeout=60
    )


def _listed() -> list[str]:
    proc = _script("--list")
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.split()


def test_the_list_holds_every_domains_grid_once():
    listed = _listed()
    assert len(listed) == len(set(listed))
    assert all((ROOT / path).is_file() for path in listed)
    names = {Path(path).stem for path in listed}
    experiments = {p.stem for p in (ROOT / "experiments").glob("*.toml")}
    # a new domain's grid (bench-*), or a value-based grid, cannot be left off the page
    wanted = {n for n in experiments if n.startswith("bench-") or n.endswith("-dqn")}
    wanted |= {n for n in experiments if n.startswith("dqn-")} - {"dqn-4x4-full"}
    for m in ("4x4", "10x10", "16x16", "24x24"):
        wanted |= {f"paper-{m}", f"sb3-{m}"}
    assert names >= wanted | {"taxi", "connect-four"}
    assert "dqn-4x4-full" not in names  # dqn-4x4's twin: one table would pool two masks


def test_the_committed_page_reports_listed_folders_only():
    made_by = next(
        line
        for line in (ROOT / "results" / "BENCHMARK.md").read_text().splitlines()
        if line.startswith("Made by `iamx report ")
    )
    folders = set(re.findall(r"results/([\w.-]+)", made_by.split(" --", 1)[0]))
    assert folders and folders <= {Path(path).stem for path in _listed()}


def test_runs_hands_every_grid_and_its_arguments_to_a_sweep(tmp_path):
    log = tmp_path / "calls"
    fake = tmp_path / "iamx"
    # a sweep that fails for one grid: the next grids still run, the exit status says so
    fake.write_text(f'#!/usr/bin/env bash\necho "$*" >> {log}\n[[ $2 != experiments/taxi.toml ]]\n')
    fake.chmod(0o755)
    proc = _script("--runs", "--jobs", "2", "--dry-run", iamx=fake)
    assert proc.returncode == 1
    assert "did not finish: taxi" in proc.stderr
    calls = log.read_text().splitlines()
    assert calls == [f"sweep {path} --jobs 2 --dry-run" for path in _listed()]


def test_bad_arguments_get_one_line_and_run_nothing(tmp_path):
    log = tmp_path / "calls"
    fake = tmp_path / "iamx"
    fake.write_text(f'#!/usr/bin/env bash\necho "$*" >> {log}\n')
    fake.chmod(0o755)
    for args, named in ((["--train"], "--runs"), (["--runs", "--out", "x"], "results/<grid name>")):
        proc = _script(*args, iamx=fake)
        assert proc.returncode == 2, args
        assert proc.stderr.count("\n") == 1 and named in proc.stderr, proc.stderr
    assert not log.exists()
