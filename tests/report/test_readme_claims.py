"""The README's table of the study's claims is `results/BENCHMARK.md`'s "Claims per
environment" as committed, verdict for verdict: the front page cannot say what the report did
not compute. It reads the committed files only: after `experiments/benchmark.sh` remakes the
page, the README's table must be brought along."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# the README's names for the page's environments
DOMAINS = {
    "μRTS 4x4": "4x4",
    "μRTS 10x10": "10x10",
    "μRTS 16x16": "16x16",
    "μRTS 24x24": "24x24",
    "Taxi-v4": "Taxi-v4",
    "Connect Four vs random": "iamx_ConnectFourVsRandom-v0",
    "Leduc hold'em vs random": "iamx_LeducHoldemVsRandom-v0",
    "JobShop 5x4": "iamx_JobShop5x4-v0",
    "Knapsack 50": "iamx_Knapsack50-v0",
    "chess vs random": "iamx_ChessVsRandom-v0",
}


def rows_after(lines: list[str], header: str) -> dict[str, list[str]]:
    """{first cell: the cells after the hidden fraction} of the table whose header starts
    with `header`."""
    start = next(i for i, line in enumerate(lines) if line.startswith(header))
    out = {}
    for line in lines[start + 2 :]:
        if not line.startswith("| "):
            break
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        out[cells[0]] = cells[2:]
    return out


def verdict(cell: str) -> str:
    """'**holds** †: 0.21 [...]' -> 'holds †'."""
    return cell.split(":")[0].replace("*", "").strip()


def test_the_readme_states_the_benchmarks_verdicts():
    page = (ROOT / "results" / "BENCHMARK.md").read_text().splitlines()
    computed = rows_after(page, "| environment | hidden (joint) | 1. on-policy collapses")
    readme = (ROOT / "README.md").read_text().splitlines()
    stated = rows_after(readme, "| domain | hidden | on-policy collapses")
    assert set(stated) == set(DOMAINS) and set(computed) == set(DOMAINS.values())
    for name, env in DOMAINS.items():
        assert [verdict(c) for c in stated[name]] == [verdict(c) for c in computed[env]], name
