"""experiments/drift_probe.py on a committed run: it pairs one snapshot's weights with another's
observation normaliser, and each number moves only with the part it is given."""

import torch

from iamx.learn.checkpoint import load_checkpoint
from tests.experiments import ROOT, load_script

RUN = ROOT / "results" / "paper-10x10" / "penalty-0.01__10x10__s1"

probe = load_script("drift_probe")


def test_each_number_moves_only_with_the_part_it_is_given(tmp_path):
    policy = load_checkpoint(RUN / "policy.pt")
    # Snapshot "490": the same weights with a fresh normaliser (mean 0, var 1, as at step 0);
    # "491": the same normaliser with every weight of the policy halved.
    fresh = dict(policy["normalizer"])
    fresh["mean"] = torch.zeros_like(fresh["mean"])
    fresh["var"] = torch.ones_like(fresh["var"])
    scaled = {k: v * 0.5 if v.dtype.is_floating_point else v for k, v in policy["model"].items()}
    paths = [RUN / "policy.pt"]
    for update, change in ((490, {"normalizer": fresh}), (491, {"model": scaled})):
        path = tmp_path / f"snap-{update}.pt"
        torch.save({**policy, "update": update, **change}, path)
        paths.append(path)
    snaps, states, table = probe.drift_table(str(RUN), [str(p) for p in paths], 2, 20, 5)
    assert [s.update for s in snaps] == [489, 490, 491] and states == 2 * 4
    assert set(table) == {(w, n) for w in (489, 490, 491) for n in (489, 490, 491)}
    # Updates 489 and 490 share their weights: their rows are the same, column by column.
    assert all(table[489, n] == table[490, n] for n in (489, 490, 491))
    # 489 and 491 share their normaliser: their columns are the same, row by row.
    assert all(table[w, 489] == table[w, 491] for w in (489, 490, 491))
    # And each part, changed, changes both numbers.
    for a, b in (((489, 489), (489, 490)), ((489, 489), (491, 489))):
        assert all(abs(x - y) > 1e-4 for x, y in zip(table[a], table[b], strict=True))
    # The numbers are an entropy of a 100-cell choice and a probability.
    for entropy, mass in table.values():
        assert 0.0 <= entropy <= torch.log(torch.tensor(100.0)).item() + 1e-6
        assert 0.0 <= mass <= 1.0
