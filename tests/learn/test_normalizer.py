"""Running observation normaliser against direct numpy statistics of the data it saw."""

import numpy as np
import pytest
import torch

from iamx.learn.normalizer import ObsNormalizer

SHAPE = (4, 4, 27)


def data(n, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.random((n, *SHAPE)) < 0.2).astype(np.float64) * rng.integers(1, 4, (n, *SHAPE))


def expected_stats(x, count_init=1e-4):
    """The prior (mean 0, var 1, count count_init) pooled with the data's own mean and var."""
    n = len(x)
    mean_d, var_d = x.mean(axis=0), x.var(axis=0)
    total = count_init + n
    mean = mean_d * n / total
    m2 = 1.0 * count_init + var_d * n + mean_d**2 * count_init * n / total
    return mean, m2 / total, total


def test_single_updates_match_numpy_statistics_of_the_data():
    x = data(300)
    norm = ObsNormalizer(SHAPE)
    for obs in x:  # the study: one observation at a time
        norm.update(obs)
    mean, var, count = expected_stats(x)
    np.testing.assert_allclose(norm.mean, mean, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(norm.var, var, rtol=1e-9, atol=1e-12)
    assert norm.count == pytest.approx(count)
    # With this many samples the prior is negligible: plain numpy mean/var.
    np.testing.assert_allclose(norm.mean, x.mean(axis=0), atol=1e-5)
    np.testing.assert_allclose(norm.var, x.var(axis=0), atol=1e-5)


def test_batch_updates_equal_single_updates():
    x = data(64, seed=1)
    single, batched = ObsNormalizer(SHAPE), ObsNormalizer(SHAPE)
    for obs in x:
        single.update(obs)
    batched.update(x[:10])
    batched.update(x[10:])
    np.testing.assert_allclose(batched.mean, single.mean, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(batched.var, single.var, rtol=1e-10, atol=1e-13)


def test_first_observation_is_normalised_with_the_pseudo_count():
    norm = ObsNormalizer((3,))
    out = norm(np.array([1.0, 0.0, 1000.0]))  # update first, then normalise
    # mean = x·1/(1+1e-4); var = (1e-4 + x²·1e-4/(1+1e-4)) / (1 + 1e-4)
    c = 1e-4
    x = np.array([1.0, 0.0, 1000.0])
    mean = x / (1 + c)
    var = (c + x**2 * c / (1 + c)) / (1 + c)
    expected = np.clip((x - mean) / np.sqrt(var + 1e-8), -10, 10)
    np.testing.assert_allclose(out, expected.astype(np.float32), rtol=1e-6)
    assert out.dtype == np.float32


def test_normalize_clips_to_ten():
    norm = ObsNormalizer((2,))
    norm.update(np.zeros((100, 2)))
    out = norm.normalize(np.array([[5.0, -5.0]]))
    assert out.tolist() == [[10.0, -10.0]]


def test_state_dict_round_trips_through_torch_load_weights_only(tmp_path):
    norm = ObsNormalizer(SHAPE)
    norm.update(data(20))
    path = tmp_path / "dir with space" / "norm.pt"
    path.parent.mkdir()
    torch.save(norm.state_dict(), path)
    restored = ObsNormalizer(SHAPE)
    restored.load_state_dict(torch.load(path, weights_only=True))
    np.testing.assert_array_equal(restored.mean, norm.mean)
    np.testing.assert_array_equal(restored.var, norm.var)
    assert restored.count == norm.count
    x = data(3, seed=7)
    np.testing.assert_array_equal(restored.normalize(x), norm.normalize(x))


def test_shape_mismatches_are_rejected():
    norm = ObsNormalizer(SHAPE)
    with pytest.raises(ValueError, match=r"expected one observation \(4, 4, 27\)"):
        norm.update(np.zeros((4, 27, 4)))
    other = ObsNormalizer((10, 10, 27))
    with pytest.raises(ValueError, match="another map"):
        other.load_state_dict(norm.state_dict())


def test_one_observation_update_is_bit_identical_to_the_pooled_formula():
    """The batch-of-one shortcut (mean x, variance 0) must give exactly the general formula's
    bits, or a resumed or reproduced study run would drift."""
    x = data(50, seed=3)
    norm = ObsNormalizer(SHAPE)
    mean, var, count = np.zeros(SHAPE), np.ones(SHAPE), 1e-4
    for obs in x:
        norm.update(obs)
        batch = obs[None]
        delta = batch.mean(axis=0) - mean
        total = count + 1
        m2 = var * count + batch.var(axis=0) * 1 + np.square(delta) * count * 1 / total
        mean, var, count = mean + delta * 1 / total, m2 / total, total
    np.testing.assert_array_equal(norm.mean, mean)
    np.testing.assert_array_equal(norm.var, var)
    assert norm.count == count


@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
def test_normalize_channels_first_gives_the_bits_of_normalize_and_an_axis_move(dtype):
    """The compiled pass the rollout uses: the same float32 bits as normalize + an axis move,
    clipped entries included (an element seen once at 0, then at 3, is 3 / ~1e-4 standard
    deviations away)."""
    x = data(40, seed=5)
    norm = ObsNormalizer(SHAPE)
    for obs in x[:30]:
        norm.update(obs)
    batch = (x[30:] * 2).astype(dtype)
    got = norm.normalize_channels_first(batch)
    want = np.ascontiguousarray(np.moveaxis(norm.normalize(batch), -1, 1))
    assert got.dtype == np.float32 and got.flags.c_contiguous and got.shape == (10, 27, 4, 4)
    assert np.abs(want).max() == 10.0  # some entries clip
    np.testing.assert_array_equal(got.view(np.int32), want.view(np.int32))
    with pytest.raises(ValueError, match="expected a batch of images"):
        norm.normalize_channels_first(batch[0])
