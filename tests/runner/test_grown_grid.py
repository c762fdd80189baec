"""A grid grown after its runs finished (one more algorithm, a [final_eval] its runs already had
by hand): the sweep trains and evaluates the new run alone and leaves every file of the finished
run as it was, as it must for a committed results folder (the reference row added to
experiments/taxi.toml and connect-four.toml)."""

from __future__ import annotations

from iamx.cli import main
from iamx.learn.final_eval import FinalEval, recorded_final_evals
from tests.runner.conftest import ONE, manifest, sweep_here, write_grid

EPISODES = 2


def _files(run_dir):
    return {p.relative_to(run_dir): p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}


def test_a_grown_grid_trains_only_its_new_run_and_keeps_the_old_one_byte_for_byte(tmp_path, capsys):
    results = tmp_path / "results"
    grid = write_grid(tmp_path / "one.toml", ONE)
    assert sweep_here(capsys, grid, results)[0] == 0
    old = results / "on-piam__4x4__s1"
    # the finished run evaluated by hand, both ways, as results/taxi's README did
    for how in ([], ["--greedy"]):
        argv = ["eval", str(old), "--mask-removed", "--episodes", str(EPISODES), "--record"]
        assert main([*argv, *how]) == 0
    before = _files(old)

    grown = {**ONE, "algorithms": ["on-piam", "off-piam"]}
    grown["final_eval"] = {"episodes": EPISODES, "modes": ["sampled", "greedy"]}
    write_grid(grid, grown)
    rc, out, _ = sweep_here(capsys, grid, results, "--dry-run")
    assert rc == 0 and "1 done, 1 pending" in out  # its hand-run evaluations count as done
    rc, _, err = sweep_here(capsys, grid, results)
    assert rc == 0, err
    assert "1 done, 1 to run" in err and "to evaluate" not in err
    assert _files(old) == before
    runs = manifest(results)["runs"]
    assert {rid: r["state"] for rid, r in runs.items()} == {
        "on-piam__4x4__s1": "done",
        "off-piam__4x4__s1": "done",
    }
    played = recorded_final_evals(results / "off-piam__4x4__s1", FinalEval(EPISODES))
    assert set(played) == {"sampled", "greedy"}
