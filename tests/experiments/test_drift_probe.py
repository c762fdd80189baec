"""experiments/drift_probe.py on a committed run: it pairs one snapshot's weights with another's
observation normaliser, and each number moves only with the part it is given."""

import shutil

import torch

from iamx.learn.checkpoint import load_checkpoint
from iamx.learn.config import preset_config
from iamx.learn.ppo import Trainer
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


def test_kept_policies_are_smaller_than_the_checkpoints_and_read_the_same(tmp_path):
    # A run of two updates, its checkpoint copied after each, as a loop beside a sweep would.
    cfg = preset_config(
        "paper", algo="penalty-0.01", map="4x4", seed=1, total_steps=256, num_steps=64,
        num_minibatches=2, update_epochs=1, checkpoint_interval=1,
    )  # fmt: skip
    run = tmp_path / "run"
    snaps = []
    for _ in range(2):
        Trainer(cfg, run).run(max_updates=1)
        snaps.append(tmp_path / f"snap-{len(snaps) + 1}.pt")
        shutil.copy(run / "checkpoints" / "latest.pt", snaps[-1])
    kept = probe.keep_policies(str(run), [str(p) for p in snaps], tmp_path / "kept")
    assert [p.name for p in kept] == ["update-00001.pt", "update-00002.pt"]
    for snap, policy in zip(snaps, kept, strict=True):
        assert policy.stat().st_size < snap.stat().st_size / 2
        assert load_checkpoint(policy)["format"] == "iamx-policy-v1"
    tables = []
    for paths in (snaps, kept):
        torch.manual_seed(0)
        tables.append(probe.drift_table(str(run), [str(p) for p in paths], 2, 20, 5)[2])
    assert tables[0] == tables[1]
    assert tables[0][1, 1] != tables[0][2, 2]  # the two updates differ
