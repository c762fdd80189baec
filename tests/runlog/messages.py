"""Synthetic run-log messages shared by the run-log tests."""

from iamx.runlog import Channel

STEPS_PER_UPDATE = 100
Stream = list[tuple[Channel, dict]]


def episode(step: int, update: int, r: float = 1.0) -> dict:
    return {
        "step": step,
        "update": update,
        "r_episode": r,
        "length": 30,
        "a_null": step % 7,
        "a_busy": step % 5,
        "a_owner": 0,
    }


def update_stats(step: int, update: int) -> dict:
    return {
        "step": step,
        "update": update,
        "policy_loss": -0.01 * update,
        "value_loss": 1.0 / update,
        "entropy": 2.5,
        "approx_kl": 1e-3 * update,
        "clip_frac": 0.125,
        "lr": 3e-4 * (1 - update / 10),
        "sps": 1234.5,
        "grad_norm_policy": 0.3,  # an extra numeric field, allowed on /update
    }


def training_messages(updates: range) -> Stream:
    """What a masked-variant run writes for `updates` (1-based), in order.

    Per update u: three training episodes ending inside its rollout, the /update message at the
    rollout's last step u * 100, then two MR episodes at that same step (MR does not advance it).
    """
    out: Stream = []
    for u in updates:
        start = (u - 1) * STEPS_PER_UPDATE
        for k in (30, 60, 90):
            out.append((Channel.TRAIN_EPISODE, episode(start + k, u - 1, r=u + k / 100)))
        end = u * STEPS_PER_UPDATE
        out.append((Channel.UPDATE, update_stats(end, u)))
        for k in range(2):
            out.append((Channel.MR_EPISODE, episode(end, u, r=-k)))
    return out
