"""One report over several results folders: one Table 2 by map, per-map IQM, one CSV, errors."""

import csv
import io
import json

import pytest

from iamx.report import ReportError, build_report, load_runs
from iamx.report.build import check_output_dir, check_output_file, folder_labels, load_results
from iamx.report.table import COLUMNS
from tests.report.conftest import append_evals, eval_message, series_messages, write_run
from tests.report.test_report_table import cells, section

TOTAL = 1000


def run(root, algo, map_name, seed, returns, mr=None):
    updates = len(returns)
    path, _ = write_run(
        root,
        f"{algo}__{map_name}__s{seed}",
        series_messages(returns, [[mr]] * updates if mr is not None else ()),
        algo=algo,
        map_name=map_name,
        seed=seed,
        total_steps=TOTAL,
    )
    return path


@pytest.fixture
def two_maps(tmp_path):
    """`paper-4x4`: on-piam seeds 1, 2 and penalty-0.1 seed 1; `paper 10x10` (a space): on-piam
    seeds 1, 2 and off-piam seed 1. One greedy evaluation, of on-piam 10x10 seed 2."""
    small, large = tmp_path / "paper-4x4", tmp_path / "paper 10x10"
    for seed in (1, 2):
        run(small, "on-piam", "4x4", seed, [40.0 + seed] * 4, mr=5.0 * seed)
        run(large, "on-piam", "10x10", seed, [10.0 * seed] * 4, mr=1.0)
    run(small, "penalty-0.1", "4x4", 1, [39.0] * 4)
    run(large, "off-piam", "10x10", 1, [30.0] * 4, mr=29.0)
    append_evals(large / "on-piam__10x10__s2" / "run.mcap", [eval_message(400, [7, 9])])
    return small, large


def test_one_table_with_a_column_group_per_map(two_maps):
    md = build_report(list(two_maps), on_warning=None)
    assert md.count("## Table 2\n") == 1
    assert (
        "6 runs (0 partial), 0 skipped, from 2 results folders: `paper-4x4` (3 runs), "
        "`paper 10x10` (3 runs)." in md
    )
    table = section(md, "Table 2")
    header = next(line for line in table.splitlines() if line.startswith("| algorithm"))
    columns = [c.strip() for c in header.strip("|").split("|")]
    metrics = ["r_episode", "a_null", "a_busy", "a_owner", "a_invalid", "t_solve", "t_first"]
    assert columns == ["algorithm", *(f"{m} {c}" for m in ("4x4", "10x10") for c in metrics)]
    rows = {
        line.split("|")[1].strip(): [c.strip() for c in line.strip("|").split("|")]
        for line in table.splitlines()
        if line.startswith("| ") and not line.startswith("| algorithm")
    }
    assert list(rows) == [
        "on-piam",
        "on-piam-MR",
        "on-piam-MR (greedy)",
        "off-piam",
        "off-piam-MR",
        "off-piam-MR (greedy)",
        "penalty-0.1",
    ]
    assert rows["on-piam"][1] == "41.50 ± 0.71 (2)"  # 4x4 r_episode
    assert rows["on-piam"][8] == "15.00 ± 7.07 (2)"  # 10x10 r_episode
    assert rows["on-piam-MR"][1] == "7.50 ± 3.54 (2)"
    assert rows["on-piam-MR (greedy)"][1] == "– (0/2 runs evaluated)"
    assert rows["on-piam-MR (greedy)"][8] == "8.00 (1/2 runs evaluated)"
    assert rows["off-piam"][1:8] == ["–"] * 7  # no off-piam runs on 4x4
    assert rows["penalty-0.1"][8:] == ["–"] * 7
    assert "One group of columns per map" in table


def test_the_cells_are_those_of_each_folder_alone(two_maps):
    small, large = two_maps
    both = build_report(list(two_maps), on_warning=None)
    for folder, offset in ((small, 1), (large, 8)):
        alone = cells(build_report(folder, on_warning=None))
        wide = {
            line.split("|")[1].strip(): [c.strip() for c in line.strip("|").split("|")]
            for line in section(both, "Table 2").splitlines()
            if line.startswith("| ") and not line.startswith("| algorithm")
        }
        for (label, _map), row in alone.items():
            assert wide[label][offset : offset + 7] == [row[c] for c in COLUMNS]


def test_iqm_is_per_map(two_maps):
    md = build_report(list(two_maps), on_warning=None)
    iqm = cells(md, "IQM per environment")
    assert iqm["on-piam", "4x4"]["runs"] == "2" and iqm["on-piam", "10x10"]["runs"] == "2"
    assert iqm["on-piam", "4x4"]["r_episode"].startswith("41.50 [")
    assert iqm["on-piam", "10x10"]["r_episode"].startswith("15.00 [")
    assert "Runs are pooled only within a map, never across maps (environments)" in md


def test_runs_list_and_csv_name_the_folder(two_maps):
    small, large = two_maps
    md = build_report(list(two_maps), on_warning=None)
    runs = section(md, "Runs")
    assert runs.strip().splitlines()[0].startswith("| results | run | algorithm |")
    assert "| paper-4x4 | on-piam__4x4__s1 | on-piam | 4x4 | 1 |" in runs
    assert "| paper 10x10 | off-piam__10x10__s1 |" in runs
    text = build_report(list(two_maps), fmt="csv", on_warning=None)
    rows = list(csv.DictReader(io.StringIO(text)))
    assert list(rows[0])[:2] == ["results", "run_id"]
    assert {r["results"] for r in rows if r["map"] == "4x4"} == {"paper-4x4"}
    assert {r["results"] for r in rows if r["map"] == "10x10"} == {"paper 10x10"}
    # The same rows as the two folders' CSVs together, plus the folder column.
    alone = [
        row
        for folder in (small, large)
        for row in csv.reader(io.StringIO(build_report(folder, fmt="csv", on_warning=None)))
    ]
    body = [row for row in alone if row[0] != "run_id"]
    assert [r[1:] for r in csv.reader(io.StringIO(text))][1:] == body


def test_a_run_id_in_two_folders_is_an_error_naming_both(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    run(a, "on-piam", "4x4", 1, [1.0])
    run(b, "on-piam", "4x4", 1, [2.0])
    run(b, "on-piam", "4x4", 2, [2.0])
    with pytest.raises(ReportError) as info:
        load_results([a, b], on_warning=None)
    message = str(info.value)
    assert "run id 'on-piam__4x4__s1' is in two results folders" in message
    assert str(a / "on-piam__4x4__s1") in message and str(b / "on-piam__4x4__s1") in message
    with pytest.raises(ReportError, match="given twice"):
        load_results([a, tmp_path / "." / "a"], on_warning=None)


def test_same_seed_under_another_run_id_is_warned(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    run(a, "on-piam", "4x4", 1, [1.0])
    path, _ = write_run(
        b, "again", series_messages([2.0]), algo="on-piam", map_name="4x4", seed=1, total_steps=10
    )
    warnings = []
    loaded = load_results([a, b], on_warning=warnings.append)
    assert len(loaded.runs) == 2
    assert warnings == [
        "runs a/on-piam__4x4__s1 and b/again are both on-piam on 4x4 with seed 1; both are counted"
    ]


def test_corrupt_and_truncated_logs_in_one_folder(two_maps, tmp_path):
    small, large = two_maps
    (small / "broken").mkdir()
    (small / "broken" / "run.mcap").write_bytes(b"not an mcap file at all")
    path = large / "on-piam__10x10__s1" / "run.mcap"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    warnings = []
    md = build_report(list(two_maps), on_warning=warnings.append)
    assert any(w.startswith("paper-4x4: skipping run 'broken'") for w in warnings)
    assert any(
        w.startswith("paper 10x10: run 'on-piam__10x10__s1' has a partial log") for w in warnings
    )
    assert "- `paper-4x4/broken`: run log is not an MCAP file" in section(md, "Skipped runs")
    wide = {
        line.split("|")[1].strip(): [c.strip() for c in line.strip("|").split("|")]
        for line in section(md, "Table 2").splitlines()
        if line.startswith("| ") and not line.startswith("| algorithm")
    }
    # The mark is on the map that holds the partial run, not on the label spanning both maps.
    assert wide["on-piam"][8].endswith(" †") and wide["on-piam-MR"][8].endswith(" †")
    assert "†" not in wide["on-piam"][1] and "on-piam" in wide
    assert "† includes partial runs" in md and "on-piam__10x10__s1." in section(md, "Table 2")
    assert "6 runs (1 partial), 1 skipped" in md  # every other run still read


def test_single_folder_report_is_unchanged_by_the_list_form(two_maps):
    small, _ = two_maps
    assert build_report([small], on_warning=None) == build_report(small, on_warning=None)
    assert load_results(small, on_warning=None).sources is None
    assert load_runs(small, on_warning=None).folders[0][0] == "paper-4x4"


def test_folder_labels_and_output_checks(tmp_path):
    assert folder_labels(["x/paper-4x4", "y/paper-10x10"]) == ["paper-4x4", "paper-10x10"]
    assert folder_labels(["x/results", "y/results"]) == ["x/results", "y/results"]
    (tmp_path / "file").write_text("x")
    with pytest.raises(ReportError, match="is an existing folder; expected a file"):
        check_output_file(tmp_path, "--out")
    with pytest.raises(ReportError, match="'file' is a file, not a folder|is a file, not a folder"):
        check_output_file(tmp_path / "file" / "REPORT.md", "--out")
    with pytest.raises(ReportError, match="--plots .* is an existing file"):
        check_output_dir(tmp_path / "file", "--plots")
    assert check_output_dir(tmp_path / "new" / "figs") == tmp_path / "new" / "figs"
    assert not (tmp_path / "new").exists()  # checking creates nothing


def write_manifest(root, grid, run_ids):
    runs = {r: {"state": "pending", "attempts": 0} for r in run_ids}
    (root / "manifest.json").write_text(
        json.dumps({"format": "iamx-manifest-v1", "grid": grid, "runs": runs})
    )


def test_grid_progress_counts_each_folders_grid_from_its_manifest(two_maps):
    small, large = two_maps
    write_manifest(small, "paper-4x4", [f"on-piam__4x4__s{s}" for s in (1, 2, 3)])
    planned = [f"{a}__10x10__s{s}" for s in (1, 2) for a in ("on-piam", "off-piam", "co-iam")]
    write_manifest(large, "paper-10x10", planned)
    path = large / "on-piam__10x10__s2" / "run.mcap"
    path.write_bytes(path.read_bytes()[:-200])  # still training: no footer yet
    md = build_report(list(two_maps), on_warning=None)
    rows = section(md, "Grid progress").splitlines()
    # penalty-0.1 4x4 s1 is here but not in the manifest: it is reported, not counted.
    assert "| `paper-4x4` | paper-4x4 | 2 of 3 | 0 | 1 | on-piam__4x4__s3 |" in rows
    assert (
        "| `paper 10x10` | paper-10x10 | 2 of 6 | 1 | 3 | on-piam__10x10__s2, co-iam__10x10__s1, "
        "off-piam__10x10__s2, co-iam__10x10__s2 |" in rows
    )
    assert md.index("## Grid progress") < md.index("## Table 2")


def test_grid_progress_is_left_out_without_a_manifest_and_warned_for_a_bad_one(two_maps):
    small, large = two_maps
    assert "## Grid progress" not in build_report(list(two_maps), on_warning=None)
    write_manifest(large, "paper-10x10", ["on-piam__10x10__s1"])
    (small / "manifest.json").write_text("{not json")
    warnings = []
    md = build_report(list(two_maps), on_warning=warnings.append)
    assert [w for w in warnings if "manifest.json" in w] == [
        f"paper-4x4: cannot read {str(small / 'manifest.json')!r} (Expecting property name "
        "enclosed in double quotes: line 1 column 2 (char 1)); its grid progress is left out"
    ]
    assert "| `paper 10x10` | paper-10x10 | 1 of 1 | 0 | 0 | – |" in section(md, "Grid progress")
    assert "`paper-4x4` |" not in section(md, "Grid progress")
    assert "6 runs (0 partial)" in md  # the runs are all still read


def test_grid_progress_names_ten_runs_at_most(tmp_path):
    root = tmp_path / "paper-24x24"
    run(root, "on-piam", "24x24", 1, [1.0] * 4)
    write_manifest(root, "paper-24x24", [f"on-piam__24x24__s{s}" for s in range(1, 14)])
    md = build_report(root, on_warning=None)
    row = next(r for r in section(md, "Grid progress").splitlines() if "paper-24x24" in r)
    assert row.endswith(
        "| 1 of 13 | 0 | 12 | "
        + ", ".join(f"on-piam__24x24__s{s}" for s in range(2, 12))
        + " and 2 more |"
    )
