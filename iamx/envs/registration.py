"""Gymnasium ids of the four study environments and of the other domains' adapters, registered
by `import iamx` (as `import ale_py` registers the Atari games).

Cheap on purpose: this module imports gymnasium only; the entry points are strings, so nothing
of the game (numba, the compiled engine, the maps) loads before `gymnasium.make` is called.

`gymnasium.make(id)` follows gymnasium's conventions: the spec declares `max_episode_steps=200`
(every game ends at 200 steps), so `make` wraps the game in `TimeLimit`, which truncates at the
same step as the game itself does. Reach the game's own methods through the wrappers the
gymnasium-1.x way: `env.get_wrapper_attr("action_masks")()` or `env.unwrapped.action_masks()`
(`gymnasium.make(id, max_episode_steps=-1)` returns the bare game). `gymnasium.make_vec(id,
num_envs=N, vectorization_mode="vector_entry_point")` returns the batched `MiningVecEnv`, which
receives `max_episode_steps` from the spec.
"""

from __future__ import annotations

import gymnasium as gym

# The study maps (`iamx.envs.maps.STUDY_MAPS`'s names, kept literal so that registering does
# not load the maps module; a test checks that both agree).
STUDY_MAP_NAMES: tuple[str, ...] = ("4x4", "10x10", "16x16", "24x24")
MAX_EPISODE_STEPS = 200  # the study's episodes: every game ends at 200 steps
CONNECT_FOUR_ID = "iamx/ConnectFourVsRandom-v0"

# The other domains (docs/domains.md): id -> gymnasium.register's keyword arguments. Each needs an
# optional extra (iamx[zoo], iamx[jumanji]), imported only when the env is made. The
# reward_threshold is the solve threshold (`iamx envs` prints it), a mean return over episodes;
# docs/domains.md says why each value.
DOMAINS: dict[str, dict[str, object]] = {
    # PettingZoo's Leduc hold'em against a random player: 6 cards, 2 betting rounds, 4 actions.
    # A learner move per betting turn: at most 2 raises a round, so a hand is over within 8.
    "iamx/LeducHoldemVsRandom-v0": {
        "entry_point": "iamx.envs.zoo:VsRandomOpponent",
        "kwargs": {"game": "leduc_holdem_v4"},
        "max_episode_steps": 8,
        # mean chips per hand: masked random play wins about 0 against random; on-piam passes
        # 1.0 at ~26k steps and levels off near 1.5 (docs/domains.md)
        "reward_threshold": 1.0,
    },
    # Jumanji's JobShop (iamx.envs.jumanji_envs): 5 jobs of up to 4 operations on 4 machines,
    # a random instance per episode; each step gives every machine a job or the no-op, -1 per
    # time step. Not a game: scheduling, MultiDiscrete([6, 6, 6, 6]).
    "iamx/JobShop5x4-v0": {
        "entry_point": "iamx.envs.jumanji_envs:JumanjiEnv",
        "kwargs": {
            "problem": "JobShop",
            "num_jobs": 5,
            "num_machines": 4,
            "max_num_ops": 4,
            "max_op_duration": 4,
        },
        # a makespan of 20 steps: masked random play averages -70 (it often leaves every machine
        # idle, which Jumanji ends with -80); dispatching whenever a job is available, -15
        "reward_threshold": -20.0,
    },
    # Jumanji's Knapsack (iamx.envs.jumanji_envs) at Jumanji's own registered size (Knapsack-v1):
    # 50 items of uniform weight and value in [0, 1], a budget of 12.5, a new instance per
    # episode; each step packs one item, the reward is its value. Combinatorial, Discrete(50).
    "iamx/Knapsack50-v0": {
        "entry_point": "iamx.envs.jumanji_envs:JumanjiEnv",
        "kwargs": {"problem": "Knapsack", "num_items": 50, "total_budget": 12.5},
        # the summed value packed: masked random play averages 13.5, packing by value/weight
        # 20.1 (100 instances each); 17.0 is half way, set before any run. Every masked PPO
        # variant's 100-episode mean passed it on every seed (results/bench-knapsack)
        "reward_threshold": 17.0,
    },
    # PettingZoo's chess as white against a random player (iamx.envs.chess_vs_random): 4672
    # actions, ~99% of them hidden; after 20 learner moves the game is adjudicated on material.
    "iamx/ChessVsRandom-v0": {
        "entry_point": "iamx.envs.chess_vs_random:ChessVsRandom",
        "kwargs": {"max_moves": 20},
        "max_episode_steps": 20,
        # +1 ahead on material (or mate), -1 behind (or an illegal move), 0 level: masked random
        # play scores -0.07 against the random player (`iamx envs`, 1000 games); on-piam passed a
        # 100-game mean of 0.25 at ~18k steps and was at 0.2-0.35 up to 44k (docs/domains.md)
        "reward_threshold": 0.25,
    },
}


def env_id(map_name: str) -> str:
    """`iamx/MicrortsMining10x10F9-v0` for "10x10"."""
    return f"iamx/MicrortsMining{map_name}F9-v0"


def register_envs() -> None:
    """Register every study map (a second call, or a second import, changes nothing)."""
    for name in STUDY_MAP_NAMES:
        if env_id(name) in gym.registry:
            continue
        gym.register(
            id=env_id(name),
            entry_point="iamx.envs.single:MiningEnv",
            vector_entry_point="iamx.envs.vector:MiningVecEnv",
            kwargs={"map": name},
            max_episode_steps=MAX_EPISODE_STEPS,
        )

    # A PettingZoo classic game against a random opponent (iamx.envs.zoo; needs iamx[zoo]).
    if CONNECT_FOUR_ID not in gym.registry:
        gym.register(
            id=CONNECT_FOUR_ID,
            entry_point="iamx.envs.zoo:VsRandomOpponent",
            kwargs={"game": "connect_four_v3"},
            # 42 cells: no game lasts longer than 21 learner moves
            max_episode_steps=21,
            # a won game (+1) is "solved" (t_solve); draws give 0, losses -1
            reward_threshold=1.0,
        )
    for id_, spec in DOMAINS.items():
        if id_ not in gym.registry:
            gym.register(id=id_, **spec)
