"""The study's four claims judged per environment by one stated rule: "Claims per environment".

The study made four claims on μRTS. A benchmark that asks whether they carry over needs the
verdicts to come from the numbers by a rule anyone can re-apply, not from reading a table; this
module is that rule, and the report prints its verdicts beside the intervals they rest on
(``results/FINDINGS.md`` then says *why* each holds or fails).

Every figure is an IQM over an algorithm's runs on one environment with its 95% percentile
bootstrap interval (`iamx.report.stats.iqm_ci`). A is *above* B when A's interval lies wholly
above B's (A.low > B.high), *below* when wholly below; otherwise the two cannot be told apart.

1. **On-policy masking collapses with its mask removed** (on-piam's MR retention,
   `iamx.report.retention`, above masked random play): holds when the interval lies below
   `KEEP` (it keeps less than half of what it trained to), fails when it lies at or above it.
2. **Off-policy masking keeps its return** (off-piam's MR retention): holds when the interval
   lies at or above `KEEP`, fails when below.
3. **The composite objective sits between** (co-iam's MR retention against on-piam's and
   off-piam's): holds when co-iam is above on-piam and not above off-piam; fails when it
   collapses with on-policy masking (its IQM within or under on-piam's interval, and below
   off-piam) or keeps more than off-policy masking (above it).
4. **Penalties fall behind** (trained returns): the best penalty variant's interval (highest
   IQM among ``penalty-*``) against the best masked PPO variant's (highest among on-piam,
   off-piam, co-iam): holds when below it, fails when the penalty's IQM reaches the masked
   variant's (level with masking in return, or ahead of it).

Otherwise a claim *cannot be told* at these runs. A variant whose runs all trained at or below
masked random play has no retention (no share to keep: "nothing to keep"); one with no runs is
"not run". "As the invalid space grows" is the hidden fraction's column beside the verdicts,
not a verdict of one environment. An interval over fewer than 4 runs spans little more than
their values, so a verdict resting on one is marked provisional (†).

The benchmark asks the first two claims' questions of its other learners too (`LEARNERS`, a
second table): whether sb3-contrib's MaskablePPO and masked DQN collapse as on-piam does, and
whether dqn-mask-elim's learnt mask keeps the return as off-piam does, by the same rules.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from iamx.envs.census import format_hidden
from iamx.report.metrics import RunMetrics
from iamx.report.retention import RetentionPoint
from iamx.report.stats import Interval, iqm_ci

__all__ = [
    "CLAIMS",
    "KEEP",
    "LEARNERS",
    "SEEDS",
    "Verdict",
    "claims_markdown",
    "judge_claims",
    "judge_learners",
]

KEEP = 0.5
"""The share of the trained return (above masked random play) that divides "collapses" from
"keeps": most of it, or less than half."""
SEEDS = 4
"""Runs per cell below which a verdict is provisional (the study's and the benchmark's seeds)."""

ON, OFF, CO = "on-piam", "off-piam", "co-iam"
MASKED = (ON, OFF, CO)
PENALTY = "penalty-"
"""The prefix of the study's penalty variants' names (penalty-0.01, penalty-0.1, ...)."""
LEARNERS = (
    ("sb3-maskable-ppo", False, "MaskablePPO collapses"),
    ("dqn-mask", False, "masked DQN collapses"),
    ("dqn-mask-elim", True, "the eliminator keeps"),
)
"""The other learners asked claims 1 and 2's question: (algorithm, the claim is that it keeps,
the column's name)."""
CLAIMS = (
    "on-policy collapses",
    "off-policy keeps",
    "composite between",
    "penalties behind",
)
"""The columns, in the study's order (module docstring)."""


@dataclass(frozen=True)
class Verdict:
    """One claim on one environment: holds, fails, cannot be told, nothing to keep or not run,
    with the intervals it rests on."""

    verdict: str
    evidence: str = ""
    provisional: bool = False

    def cell(self) -> str:
        mark = " †" if self.provisional else ""
        word = f"**{self.verdict}**" if self.verdict in ("holds", "fails") else self.verdict
        return f"{word}{mark}" + (f": {self.evidence}" if self.evidence else "")


def _above(a: Interval, b: Interval) -> bool:
    return a.low > b.high


def _below(a: Interval, b: Interval) -> bool:
    return a.high < b.low


def _text(ci: Interval, digits: int = 2) -> str:
    return f"{ci.point:.{digits}f} [{ci.low:.{digits}f}, {ci.high:.{digits}f}] ({ci.n})"


def _few(*cis: Interval) -> bool:
    return any(ci.n < SEEDS for ci in cis)


def _missing(algo: str, trained: dict[str, Interval]) -> Verdict:
    """`algo` has no retention: its runs trained at masked random play or below, or it has none."""
    if algo not in trained:
        return Verdict("not run")
    ci = trained[algo]
    return Verdict("nothing to keep", f"trained {_text(ci)}, not above random play", _few(ci))


def _share(
    algo: str, kept: dict[str, Interval], trained: dict[str, Interval], *, keeps: bool
) -> Verdict:
    """Claims 1 and 2: `algo`'s retention against `KEEP`; `keeps`: the claim is that it keeps."""
    if algo not in kept:
        return _missing(algo, trained)
    r = kept[algo]
    if r.high < KEEP:
        verdict = "fails" if keeps else "holds"
    elif r.low >= KEEP:
        verdict = "holds" if keeps else "fails"
    else:
        verdict = "cannot be told"
    return Verdict(verdict, _text(r), _few(r))


def _between(kept: dict[str, Interval], trained: dict[str, Interval]) -> Verdict:
    """Claim 3 (module docstring)."""
    for algo in (CO, ON, OFF):
        if algo not in kept:
            missing = _missing(algo, trained)
            return Verdict(missing.verdict, f"{algo} {missing.verdict}", missing.provisional)
    co, on, off = kept[CO], kept[ON], kept[OFF]
    if _above(co, on) and not _above(co, off):
        verdict = "holds"
    elif (co.point <= on.high and _below(co, off)) or _above(co, off):
        verdict = "fails"
    else:
        verdict = "cannot be told"
    return Verdict(verdict, _text(co), _few(co, on, off))


def _behind(trained: dict[str, Interval]) -> Verdict:
    """Claim 4 (module docstring)."""
    penalties = {a: ci for a, ci in trained.items() if a.startswith(PENALTY)}
    masked = {a: ci for a, ci in trained.items() if a in MASKED}
    if not penalties or not masked:
        return Verdict("not run", "no penalty run" if not penalties else "no masked PPO run")
    p_algo, p = max(penalties.items(), key=lambda kv: kv[1].point)
    m_algo, m = max(masked.items(), key=lambda kv: kv[1].point)
    if _below(p, m):
        verdict = "holds"
    elif p.point >= m.point:
        verdict = "fails"
    else:
        verdict = "cannot be told"
    return Verdict(verdict, f"{p_algo} {_text(p)} vs {m_algo} {_text(m)}", _few(p, m))


Intervals = dict[str, tuple[dict[str, Interval], dict[str, Interval]]]
"""Per environment: each algorithm's trained-return intervals and its retention intervals."""


def _intervals(metrics: Sequence[RunMetrics], points: Sequence[RetentionPoint]) -> Intervals:
    """The `Intervals` of `metrics` and their retention marks `points`."""
    returns: dict[str, dict[str, list[float]]] = {}
    for m in metrics:
        if m.train.r_episode is not None:
            returns.setdefault(m.map, {}).setdefault(m.algo, []).append(float(m.train.r_episode))
    shares: dict[str, dict[str, list[float]]] = {}
    for p in points:
        shares.setdefault(p.env, {}).setdefault(p.algo, []).append(p.retention)
    return {
        env: (
            {a: iqm_ci([v]) for a, v in by_algo.items()},
            {a: iqm_ci([v]) for a, v in shares.get(env, {}).items()},
        )
        for env, by_algo in returns.items()
    }


def _study(intervals: Intervals) -> dict[str, tuple[Verdict, ...]]:
    out: dict[str, tuple[Verdict, ...]] = {}
    for env, (trained, kept) in intervals.items():
        if not any(a in MASKED or a.startswith(PENALTY) for a in trained):
            continue  # no study variant here (a value-based grid alone): nothing to judge
        out[env] = (
            _share(ON, kept, trained, keeps=False),
            _share(OFF, kept, trained, keeps=True),
            _between(kept, trained),
            _behind(trained),
        )
    return out


def _learners(intervals: Intervals) -> dict[str, tuple[Verdict, ...]]:
    out: dict[str, tuple[Verdict, ...]] = {}
    for env, (trained, kept) in intervals.items():
        if any(algo in trained for algo, _keeps, _name in LEARNERS):
            out[env] = tuple(_share(a, kept, trained, keeps=k) for a, k, _name in LEARNERS)
    return out


def judge_claims(
    metrics: Sequence[RunMetrics], points: Sequence[RetentionPoint]
) -> dict[str, tuple[Verdict, ...]]:
    """Per environment of `metrics` with a study variant, the verdict on each of `CLAIMS`
    (module docstring), from the runs' trained returns and their retention marks `points`
    (`measure_retention`)."""
    return _study(_intervals(metrics, points))


def judge_learners(
    metrics: Sequence[RunMetrics], points: Sequence[RetentionPoint]
) -> dict[str, tuple[Verdict, ...]]:
    """Per environment with one of `LEARNERS`, claims 1 and 2's rule asked of it: whether the
    field's masked PPO and masked DQN collapse as on-piam does, and whether the learnt
    eliminator keeps its return as off-piam does."""
    return _learners(_intervals(metrics, points))


def _rows(
    verdicts: dict[str, tuple[Verdict, ...]],
    metrics: Sequence[RunMetrics],
    hidden: Callable[[str], float | None],
) -> list[str]:
    from iamx.report.table import map_sort_key

    sources = {m.map: m.env.source or m.map for m in metrics}
    rows = []
    for env in sorted(verdicts, key=map_sort_key):
        fraction = hidden(sources[env])
        shown = "–" if fraction is None else format_hidden(fraction)
        rows.append(f"| {env} | {shown} | " + " | ".join(v.cell() for v in verdicts[env]) + " |")
    return rows


def _table(columns: Sequence[str], rows: list[str]) -> list[str]:
    header = ["environment", "hidden (joint)", *columns]
    return ["| " + " | ".join(header) + " |", "|---|---:|" + "---|" * len(columns), *rows]


def claims_markdown(
    metrics: Sequence[RunMetrics],
    points: Sequence[RetentionPoint],
    hidden: Callable[[str], float | None],
) -> str:
    """The report's "Claims per environment" section (module docstring): the study's claims,
    then the same rule asked of the other learners, in Table 2's order with each environment's
    hidden fraction as `hidden` measured it; "" with nothing to judge."""
    intervals = _intervals(metrics, points)  # one bootstrap per cell, for both tables
    study, others = _study(intervals), _learners(intervals)
    if not study and not others:
        return ""
    parts = []
    if study:
        caption = (
            "**Claims per environment**: the study's four claims judged by one rule "
            "(`iamx.report.claims`) on IQMs over seeds with their 95% bootstrap intervals. "
            'Claims 1-3 read MR retention ("MR retention per environment", below): on-policy '
            "masking (on-piam) collapses when its "
            f"interval lies below {KEEP:.2f} (less than half the trained return kept), "
            f"off-policy masking (off-piam) keeps its return when its interval lies at or above "
            f"{KEEP:.2f}, and co-iam sits between when its interval lies above on-piam's and not "
            "above off-piam's (it fails when it collapses with on-piam, or keeps more than "
            "off-piam). Claim 4 reads trained returns: the best penalty variant falls behind "
            "when its interval lies below the best masked PPO variant's, and fails when its IQM "
            "reaches that variant's. Anything else cannot be told at these runs; a variant "
            "whose runs all trained at or below masked random play has nothing to keep. The "
            f"number in parentheses is the runs; † marks a verdict resting on fewer than {SEEDS}."
        )
        columns = [f"{i}. {c}" for i, c in enumerate(CLAIMS, 1)]
        parts += [caption, "", *_table(columns, _rows(study, metrics, hidden))]
    if others:
        caption = (
            "**The same rule asked of the other learners**: whether sb3-contrib's MaskablePPO "
            "and masked DQN (dqn-mask) collapse with their masks removed as on-piam does "
            "(claim 1's rule), and whether dqn-mask-elim, which learns the mask in a network of "
            "its own and plays unmasked over what it predicts valid, keeps its return as "
            "off-piam does (claim 2's)."
        )
        columns = [name for _algo, _keeps, name in LEARNERS]
        parts += [
            *([""] if parts else []),
            caption,
            "",
            *_table(columns, _rows(others, metrics, hidden)),
        ]
    return "\n".join(parts) + "\n"
