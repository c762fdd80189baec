"""Value-based learning, pinned: masked Double DQN on 4x4, iamx's own μRTS mining task, and on
gymnasium's Taxi-v4, seed 1, at the settings of experiments/dqn-4x4.toml and
experiments/dqn-taxi.toml over a short schedule (ε falls over its first 10% or 30%).

4x4 trains dqn-mask-elim, whose Q-values train exactly as dqn-mask's (tests/learn/test_dqn.py),
so the one run pins both dqn-mask's learning and the elimination network's mask-removed play.
Over 30,720 steps, measured: training returns of 1 up to 16k steps, 36 at 22k, 40 (the near
pile mined out) from 25k on, the last 10 at 39.3; with the mask removed it then scores 38.00
greedy over 10 games (dqn-mask, the same Q-values played over all actions: 1.00 at 20k).

Taxi over 40,000 steps (40,960 trained), measured: the
ε-greedy training return rises from about -190 (the masked random walk's) to -168 at 30k steps
and -32 at 40k. Both runs train at once, as subprocesses with one torch thread each, so the
pair costs the time of one run on a 2-core machine."""

import subprocess
import sys

import pytest

from iamx.report.build import summarize_run

#: total_steps of each run (what ε's schedule spans); a run trains whole updates of 2,048 steps
STEPS = {"4x4": 30_720, "Taxi-v4": 40_000}
ALGO = {"4x4": "dqn-mask-elim", "Taxi-v4": "dqn-mask"}
SETTINGS = {
    "4x4": dict(
        preset="fast", dqn_train_freq=16, learning_rate=1e-3, dqn_n_step=3,
        dqn_target_update=1000, dqn_learning_starts=2000,
    ),
    "Taxi-v4": dict(
        preset="taxi", num_envs=8, num_steps=256, dqn_train_freq=8, learning_rate=1e-3,
        dqn_n_step=3, dqn_target_update=500, dqn_learning_starts=2000, dqn_eps_fraction=0.3,
    ),
}  # fmt: skip
#: mean training return over the last 10 episodes: 4x4's near pile gives 40; Taxi's masked
#: random walk about -190, a delivered passenger +20 minus the steps taken
THRESHOLD = {"4x4": 30.0, "Taxi-v4": -100.0}
#: 4x4's mask-removed greedy return over 10 games: dqn-mask's collapses to about 1
MR_THRESHOLD = 30.0

_TRAIN = """
import sys, json
from iamx.learn.config import preset_config
from iamx.learn.learner import make_learner
env, out, steps, settings = sys.argv[1], sys.argv[2], int(sys.argv[3]), json.loads(sys.argv[4])
cfg = preset_config(
    settings.pop("preset"), algo=settings.pop("algo"), map=env, seed=1, total_steps=steps,
    torch_threads=1, mr_eval=False, **settings
)
print(make_learner(cfg, out).run())
"""


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    import json

    root = tmp_path_factory.mktemp("dqn-learning")
    procs = {
        env: subprocess.Popen(
            [
                *(sys.executable, "-c", _TRAIN, env, str(root / env), str(STEPS[env])),
                json.dumps({**kw, "algo": ALGO[env]}),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for env, kw in SETTINGS.items()
    }
    for env, proc in procs.items():
        out, _ = proc.communicate(timeout=900)
        assert proc.returncode == 0, f"{env} failed:\n{out}"
        assert "'status': 'done'" in out, out
    return root


@pytest.mark.slow
@pytest.mark.parametrize("env", list(SETTINGS))
def test_masked_dqn_learns(trained, env):
    metrics = summarize_run(trained / env).to_json()
    assert metrics["steps"] >= STEPS[env]
    assert metrics["train"]["r_episode"] >= THRESHOLD[env], metrics["train"]


@pytest.mark.slow
def test_the_elimination_network_keeps_the_return_without_the_mask(trained):
    from iamx.learn.evaluate import evaluate_run

    result = evaluate_run(trained / "4x4", episodes=10, mask_removed=True, deterministic=True)
    stats = result.stats()
    assert stats["r_episode"]["mean"] >= MR_THRESHOLD, stats
