"""The study's four claims judged per environment (iamx.report.claims): each verdict from the
rule its module states, on runs whose retention and returns are known by construction."""

import pytest

import iamx.report.retention as retention
from iamx.report import build_report
from iamx.report.claims import claims_markdown, judge_claims, judge_learners
from iamx.report.retention import measure_retention
from tests.report.conftest import microrts_env
from tests.report.test_report_table import cells
from tests.report.test_retention import HIDDEN, LEDUC_ENV, metrics, run

RANDOM = {"4x4": 0.0, "leduc": -1.0}  # masked random play's return, by construction


def seeds(root, algo, env, trained, mr):
    """Four seeds of `algo`: trained and MR returns (MR None: a penalty variant)."""
    for seed, (t, r) in enumerate(zip(trained, mr or [None] * 4, strict=True), 1):
        run(root, f"{algo}__{env['name']}__s{seed}", algo, env, t, r, seed=seed)


@pytest.fixture
def study(tmp_path):
    root = tmp_path / "results"
    root.mkdir()
    mr4 = microrts_env("4x4")
    # 4x4 as the study found it: on-piam keeps ~10%, off-piam all, co-iam ~60%, penalties behind
    seeds(root, "on-piam", mr4, [40, 40, 40, 40], [2, 4, 4, 6])
    seeds(root, "off-piam", mr4, [40, 40, 40, 40], [39, 40, 40, 40])
    seeds(root, "co-iam", mr4, [40, 40, 40, 40], [22, 24, 24, 26])
    seeds(root, "penalty-0.1", mr4, [18, 20, 20, 22], None)
    # leduc (floor -1) contradicting it: on-piam keeps all, off-piam ~20%, co-iam more than
    # off-piam, a penalty ahead of masking; and a seed of co-iam that never left random play
    seeds(root, "on-piam", LEDUC_ENV, [1, 1, 1, 1], [1, 1, 1, 1])
    seeds(root, "off-piam", LEDUC_ENV, [1, 1, 1, 1], [-0.6, -0.6, -0.6, -0.6])
    seeds(root, "co-iam", LEDUC_ENV, [1, 1, 1, -1], [0.4, 0.4, 0.4, -1])
    seeds(root, "penalty-0.01", LEDUC_ENV, [1.5, 1.5, 1.5, 1.5], None)
    return root


def verdicts(root):
    ms = metrics(root)
    points = measure_retention(ms, HIDDEN.get, random=RANDOM.get).points
    return {env: [v.verdict for v in vs] for env, vs in judge_claims(ms, points).items()}, ms


def test_the_study_holds_where_built_to_and_fails_where_built_to(study):
    got, _ = verdicts(study)
    assert got["4x4"] == ["holds", "holds", "holds", "holds"]
    assert got["leduc"] == ["fails", "fails", "fails", "fails"]


def test_overlapping_intervals_cannot_be_told(tmp_path):
    root = tmp_path / "results"
    root.mkdir()
    mr4 = microrts_env("4x4")
    # on-piam's seeds straddle KEEP; co-iam's overlap both; the penalty's overlap the masked
    seeds(root, "on-piam", mr4, [40, 40, 40, 40], [4, 12, 28, 36])
    seeds(root, "off-piam", mr4, [40, 40, 40, 40], [8, 16, 32, 40])
    seeds(root, "co-iam", mr4, [40, 40, 40, 40], [6, 14, 30, 38])
    seeds(root, "penalty-0.1", mr4, [30, 36, 38, 40], None)
    got, _ = verdicts(root)
    assert got["4x4"] == ["cannot be told"] * 4


def test_no_share_to_keep_few_runs_and_absent_variants_say_so(tmp_path):
    root = tmp_path / "results"
    root.mkdir()
    mr4 = microrts_env("4x4")
    seeds(root, "on-piam", mr4, [40, 40, 40, 40], [0, 0, 0, 0])
    run(root, "off-piam__4x4__s1", "off-piam", mr4, 0.0, 0.0)  # at the floor: nothing to keep
    run(root, "off-piam__4x4__s2", "off-piam", mr4, 0.0, 0.0)
    ms = metrics(root)
    points = measure_retention(ms, HIDDEN.get, random=RANDOM.get).points
    on, off, co, pen = judge_claims(ms, points)["4x4"]
    assert (on.verdict, on.provisional) == ("holds", False)
    assert (off.verdict, off.provisional) == ("nothing to keep", True)  # 2 runs
    assert "0.00 [0.00, 0.00] (2)" in off.evidence
    assert co.verdict == "not run" and "co-iam" in co.evidence
    assert pen.verdict == "not run"
    md = claims_markdown(ms, points, HIDDEN.get)
    row = cells("## C\n\n" + md, "C")["4x4", "80.0%"]
    assert row["1. on-policy collapses"] == "**holds**: 0.00 [0.00, 0.00] (4)"
    assert row["2. off-policy keeps"].startswith("nothing to keep †: trained 0.00")


def test_an_environment_without_a_study_variant_is_not_judged(tmp_path):
    root = tmp_path / "results"
    root.mkdir()
    seeds(root, "dqn-none", microrts_env("4x4"), [40, 40, 40, 40], None)
    ms = metrics(root)
    points = measure_retention(ms, HIDDEN.get, random=RANDOM.get).points
    assert judge_claims(ms, points) == {} and judge_learners(ms, points) == {}
    assert claims_markdown(ms, points, HIDDEN.get) == ""


def test_the_report_prints_the_verdicts_after_its_headline(study, tmp_path, monkeypatch):
    monkeypatch.setattr(retention, "_census_joint", HIDDEN.__getitem__)
    monkeypatch.setattr(retention, "_random_return", RANDOM.__getitem__)
    md = build_report(study, tmp_path / "report" / "REPORT.md", on_warning=None)
    table = cells(md, "Claims per environment")
    assert table["4x4", "80.0%"]["3. composite between"] == "**holds**: 0.60 [0.55, 0.65] (4)"
    penalty = table["leduc", "30.0%"]["4. penalties behind"]
    assert penalty.startswith("**fails**: penalty-0.01 1.50 [1.50, 1.50] (4) vs")
    sections = ("At a glance", "Claims per environment", "Table 2", "MR retention per environment")
    order = [md.index(f"## {s}\n") for s in sections]
    assert order == sorted(order)


def test_the_other_learners_are_asked_claims_one_and_two(tmp_path, monkeypatch):
    root = tmp_path / "results"
    root.mkdir()
    mr4 = microrts_env("4x4")
    seeds(root, "dqn-mask", mr4, [40, 40, 40, 40], [0, 1, 1, 2])
    seeds(root, "dqn-mask-elim", mr4, [40, 40, 40, 40], [36, 38, 38, 40])
    ms = metrics(root)
    points = measure_retention(ms, HIDDEN.get, random=RANDOM.get).points
    assert judge_claims(ms, points) == {}  # no study variant: no row of the study's table
    sb3, dqn, elim = judge_learners(ms, points)["4x4"]
    assert (sb3.verdict, dqn.verdict, elim.verdict) == ("not run", "holds", "holds")
    md = claims_markdown(ms, points, HIDDEN.get)
    assert "**Claims per environment**" not in md
    row = cells("## C\n\n" + md, "C")["4x4", "80.0%"]
    assert row["the eliminator keeps"] == "**holds**: 0.95 [0.90, 1.00] (4)"
