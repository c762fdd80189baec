"""What the cross-domain benchmark (results/BENCHMARK.md) needs of `iamx report`: a grid that is
partly done (`--finished-only`), a cost-like threshold in the pooled IQM, and the hidden-fraction
table beside mr_retention.png."""

import json

import pytest

import iamx.report.retention as retention
from iamx.cli import main
from iamx.envs.census import census
from iamx.report import build_report, load_runs
from iamx.report.stats import iqm_ci
from iamx.report.table import pooled_iqm_rows
from tests.report.conftest import TAXI_ENV, series_messages, write_run
from tests.report.test_report_table import cells, section

JOBSHOP_ENV = {**TAXI_ENV, "name": "JobShop-v0", "source": "JobShop-v0", "solve_threshold": -20.0}
"""A cost-like env: a return is minus the makespan, solved at -20 (as iamx/JobShop5x4-v0)."""


def gym_run(root, algo, seed, returns, *, env=TAXI_ENV, mr=None):
    """A gymnasium-env run of one training episode per update; returns its log's path and the
    size after each message (to cut it, as a run still training has no footer yet)."""
    return write_run(
        root,
        f"{algo}__{env['name']}__s{seed}",
        series_messages(returns, [[r] for r in mr] if mr else (), fmt="gymnasium"),
        algo=algo,
        map_name=env["name"],
        seed=seed,
        total_steps=100 * len(returns),
        env=env,
    )


def manifest(root, run_ids):
    runs = {r: {"state": "pending", "attempts": 0} for r in run_ids}
    (root / "manifest.json").write_text(json.dumps({"grid": root.name, "runs": runs}))


@pytest.fixture
def half_done(tmp_path):
    """A grid of three runs: one finished, one still training (no footer), one not started."""
    root = tmp_path / "bench-taxi"
    gym_run(root, "on-piam", 1, [8.0] * 6)
    path, sizes = gym_run(root, "on-piam", 2, [-200.0] * 6)
    path.write_bytes(path.read_bytes()[: sizes[3]])  # two updates in, still training
    manifest(root, [f"on-piam__Taxi-v4__s{s}" for s in (1, 2, 3)])
    return root


def test_finished_only_leaves_a_runs_mid_training_returns_out_and_names_it(half_done):
    used = build_report(half_done, on_warning=None)
    assert cells(used)["on-piam †", "Taxi-v4"]["r_episode"].startswith("-96.00 ± ")  # mixed in
    md = build_report(half_done, on_warning=None, finished_only=True)
    assert cells(md)["on-piam", "Taxi-v4"]["r_episode"] == "8.00 (1)"
    assert "1 run (0 partial), 0 skipped, 1 pending (left out)." in md
    pending = section(md, "Pending runs")
    assert "- `on-piam__Taxi-v4__s2`: its log reaches step 200 of 600" in pending
    assert "on-piam__Taxi-v4__s1" not in pending
    # the grid still counts it as partial, the third run as missing
    assert "| `bench-taxi` | bench-taxi | 1 of 3 | 1 | 1 |" in section(md, "Grid progress")
    assert "## Pending runs" not in used


def test_a_run_stopped_before_its_last_step_is_not_finished(tmp_path):
    """A signal (a sweep stopping at the end of a session) closes the log cleanly mid-run: the
    log is complete, the run is not (its trainer's progress.json says so), and its
    mid-training returns are left out as pending."""
    root = tmp_path / "bench-taxi"
    gym_run(root, "on-piam", 1, [8.0] * 6)
    (root / "on-piam__Taxi-v4__s1" / "progress.json").write_text(
        json.dumps({"step": 600, "update": 6, "total_steps": 600})
    )
    log, _ = write_run(
        root,
        "on-piam__Taxi-v4__s2",
        series_messages([-200.0] * 6, (), fmt="gymnasium"),
        algo="on-piam",
        map_name="Taxi-v4",
        seed=2,
        total_steps=1200,  # stopped at 600: half way
        env=TAXI_ENV,
    )
    (log.parent / "progress.json").write_text(
        json.dumps({"step": 600, "update": 6, "total_steps": 1200})
    )
    manifest(root, [f"on-piam__Taxi-v4__s{s}" for s in (1, 2)])
    stopped = next(r.metrics for r in load_runs(root, on_warning=None).runs if r.metrics.seed == 2)
    assert stopped.complete and not stopped.finished
    md = build_report(root, on_warning=None, finished_only=True)
    assert cells(md)["on-piam", "Taxi-v4"]["r_episode"] == "8.00 (1)"
    assert "- `on-piam__Taxi-v4__s2`: its log reaches step 600 of 1,200" in md
    assert "| `bench-taxi` | bench-taxi | 1 of 2 | 1 | 0 |" in section(md, "Grid progress")
    used = build_report(root, on_warning=None)  # used by default, and marked
    assert "† includes partial runs" in used and "on-piam__Taxi-v4__s2" in section(used, "Table 2")
    assert "stopped at 50%" in section(used, "Runs")


def test_finished_only_from_the_command_line(half_done, tmp_path, capsys):
    out = tmp_path / "R.md"
    argv = ["report", str(half_done), "--finished-only", "--out", str(out)]
    assert main(argv) == 0
    md = out.read_text()
    assert "--finished-only" in md.splitlines()[2] and "## Pending runs" in md


def test_a_negative_threshold_pools_as_a_cost_ratio(tmp_path):
    # JobShop-like: -20 solves; -40 is twice the cost (0.5), -10 half of it (2.0). A return of 0
    # or more is off that scale and is left out.
    shop = tmp_path / "shop"
    for seed, r in ((1, -40.0), (2, -20.0), (3, -10.0), (4, 0.0)):
        gym_run(shop, "on-piam", seed, [r] * 4, env=JOBSHOP_ENV)
    taxi = tmp_path / "taxi"
    gym_run(taxi, "on-piam", 1, [8.0] * 4)
    folders = [shop, taxi]
    md = build_report(folders, normalize="threshold", on_warning=None)
    row = cells(md, "IQM over environments")["on-piam", "JobShop-v0, Taxi-v4"]
    ci = iqm_ci([[0.5, 1.0, 2.0], [1.0]])
    assert row["runs"] == "4"
    assert row["r_episode / solve_threshold"] == f"{ci.point:.2f} [{ci.low:.2f}, {ci.high:.2f}]"
    (item,) = pooled_iqm_rows([r.metrics for r in load_runs(shop, on_warning=None).runs])
    assert item.runs == 3 and item.envs == ("JobShop-v0",)


def test_the_hidden_fraction_table_is_the_census_iamx_envs_prints(tmp_path, monkeypatch):
    # a Discrete env that forbids 2 of its 5 actions in every state: 40% by construction
    source = "tests.envs.userenvs:InfoMaskEnv-v0"
    env = {**TAXI_ENV, "name": source, "source": source, "nvec": [5]}
    root = tmp_path / "results"
    gym_run(root, "on-piam", 1, [3.0] * 4, env=env, mr=[1.0] * 4)
    gym_run(root, "on-piam", 1, [3.0] * 4, env={**TAXI_ENV, "source": "Nope-v9"})
    monkeypatch.setattr(retention, "CENSUS_STEPS_REPORT", 64)  # the table states the steps
    retention._census_joint.cache_clear()
    try:
        md = build_report(root, tmp_path / "out" / "R.md", on_warning=None)
    finally:
        retention._census_joint.cache_clear()
    table = section(md, "Hidden fraction per environment")
    assert "over the states of 64 steps of masked random play (seed 0)" in table
    c = census(source, steps=64)
    assert c.joint == pytest.approx(0.4)
    assert f"| {source} | Discrete(5) | info | {c.joint:.1%} | – |" in table
    assert "| Taxi-v4 | – | – | not measured: unknown environment 'Nope-v9'" in table
    assert md.index("## Hidden fraction per environment") < md.index("## Learning curves")
