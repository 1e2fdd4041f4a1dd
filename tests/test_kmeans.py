"""K-means: a NumPy Lloyd reference, quality against best-of-10, masks, empty clusters, warm-start
identity, canonical order, jit/vmap agreement and input validation. Shapes are small (N=45) and the
jitted functions are shared at module level, so the file compiles each variant once."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from marl_cluster.control.kmeans import Clusters, check_points, kmeans, kmeans_pp_init

N = 45
ITERS = 15
KM = jax.jit(kmeans, static_argnames=("k", "iters"))
# Many seeds on one point set, for the quality test.
KM_SEEDS = jax.jit(jax.vmap(kmeans, in_axes=(0, None, None, None, None)), static_argnums=(3, 4))
KM_N10 = jax.jit(lambda key, x, m, k, iters: kmeans(key, x, m, k, iters, n_init=10), static_argnums=(3, 4))
# A batch of battles, cold and warm.
KM_BATCH = jax.jit(jax.vmap(kmeans, in_axes=(0, 0, 0, None, None)), static_argnums=(3, 4))
KM_BATCH_WARM = jax.jit(jax.vmap(kmeans, in_axes=(0, 0, 0, None, None, 0)), static_argnums=(3, 4))
ALL = np.ones(N, bool)


# --- army-like point sets (float32, no exact ties) -------------------------------------------------


def blobs(rng, n=N, n_blobs=3):
    """Squads: gaussian blobs around well-spread centers."""
    c = np.array([[5.0, 5.0], [25.0, 8.0], [14.0, 24.0], [30.0, 28.0]])[:n_blobs]
    c = c + rng.normal(0, 1, c.shape)
    return (c[np.arange(n) % n_blobs] + rng.normal(0, 1.5, (n, 2))).astype(np.float32)


def arc(rng, n=N):
    """A concave two-rank arc (the flat map's crane wing)."""
    a = np.linspace(-1.2, 1.2, n) + rng.normal(0, 0.02, n)
    r = 12 + (np.arange(n) % 2) * 1.6 + rng.normal(0, 0.2, n)
    return np.stack([20 + r * np.cos(a), 20 + r * np.sin(a)], 1).astype(np.float32)


def line(rng, n=N):
    """A single file of units with a little jitter."""
    return np.stack([np.linspace(0, 40, n) + rng.normal(0, 0.2, n), 5 + rng.normal(0, 0.5, n)], 1).astype(
        np.float32
    )


SETS = {"blobs": blobs, "arc": arc, "line": line}


# --- NumPy references ----------------------------------------------------------------------------


def lloyd_np(x, centers, iters):
    """Plain Lloyd in float64: `iters` (assign, mean) steps, then a last assignment."""
    x, c = x.astype(np.float64), centers.astype(np.float64)
    for _ in range(iters):
        lab = ((x[:, None] - c[None]) ** 2).sum(-1).argmin(1)
        counts = np.bincount(lab, minlength=len(c))
        assert (counts > 0).all(), "reference data must not empty a cluster"
        c = np.stack([x[lab == j].mean(0) for j in range(len(c))])
    d2 = ((x[:, None] - c[None]) ** 2).sum(-1)
    return d2.argmin(1), c, d2.min(1).sum()


def best_of_10_np(x, k, rng):
    """Standard K-means: 10 k-means++ seedings, Lloyd to convergence, the lowest inertia."""
    x = x.astype(np.float64)
    best = np.inf
    for _ in range(10):
        c = [x[rng.integers(len(x))]]
        for _ in range(1, k):
            d = ((x[:, None] - np.array(c)[None]) ** 2).sum(-1).min(1)
            c.append(x[rng.choice(len(x), p=d / d.sum())])
        c = np.array(c)
        for _ in range(300):
            lab = ((x[:, None] - c[None]) ** 2).sum(-1).argmin(1)
            new = np.stack([x[lab == j].mean(0) if (lab == j).any() else c[j] for j in range(k)])
            if np.array_equal(new, c):
                break
            c = new
        best = min(best, ((x[:, None] - c[None]) ** 2).sum(-1).min(1).sum())
    return best


# --- tests -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(SETS))
def test_matches_numpy_lloyd_from_same_centers(name):
    rng = np.random.default_rng(3)
    x = SETS[name](rng)
    c0 = x[rng.choice(N, 4, replace=False)]  # distinct points: no cluster starts empty
    lab, centers, inertia = lloyd_np(x, c0, ITERS)
    got = KM(None, x, ALL, k=4, iters=ITERS, init_centers=c0)
    np.testing.assert_array_equal(np.asarray(got.labels), lab)
    np.testing.assert_allclose(np.asarray(got.centers), centers, atol=1e-5, rtol=1e-6)
    np.testing.assert_allclose(float(got.inertia), inertia, rtol=1e-5)
    assert bool(got.alive.all())


def typed(rng, x, n_types=2, type_weight=10.0, health_weight=2.0):
    """Positions with an interleaved type one-hot times `type_weight` and a random health fraction
    times `health_weight` after them: the points `kmeans_features` clusters."""
    t = np.arange(len(x)) % n_types
    hot = np.eye(n_types, dtype=np.float32)[t] * type_weight
    health = rng.uniform(0.2, 1.0, (len(x), 1)).astype(np.float32) * health_weight
    return np.concatenate([x, hot, health], axis=1).astype(np.float32), t


@pytest.mark.parametrize("name", list(SETS))
def test_weighted_features_match_numpy_lloyd_from_same_centers(name):
    """On positions plus a weighted type one-hot and health (D = 5) K-means is the same Lloyd
    iteration as the float64 reference, and with a type weight far above the army's extent every
    cluster holds one type only."""
    rng = np.random.default_rng(5)
    x, t = typed(rng, SETS[name](rng), type_weight=60.0)
    c0 = x[[0, 1, 2, 3]]  # two of each type: distinct points, no cluster starts empty
    lab, centers, inertia = lloyd_np(x, c0, ITERS)
    got = KM(None, x, ALL, k=4, iters=ITERS, init_centers=c0)
    np.testing.assert_array_equal(np.asarray(got.labels), lab)
    np.testing.assert_allclose(np.asarray(got.centers), centers, atol=1e-4, rtol=1e-6)
    np.testing.assert_allclose(float(got.inertia), inertia, rtol=1e-5)
    for j in range(4):
        assert len(set(t[np.asarray(got.labels) == j])) == 1, j
    # the positions of the centres are the members' mean positions
    for j in range(4):
        np.testing.assert_allclose(np.asarray(got.centers)[j, :2], x[np.asarray(got.labels) == j, :2].mean(0),
                                   atol=1e-4)


def test_weighted_features_cold_start_is_good_and_canonical():
    """A cold start on D = 5 points: within 5 % of a NumPy best-of-10 (median of 10 seeds), and its
    groups ordered by the angle of their centres' positions around the alive centroid."""
    rng = np.random.default_rng(11)
    x, _ = typed(rng, blobs(rng))
    keys = jax.random.split(jax.random.PRNGKey(0), 10)
    ref = best_of_10_np(x, 4, rng)
    got = KM_SEEDS(keys, x, ALL, 4, ITERS)
    assert np.median(np.asarray(got.inertia) / ref) <= 1.05
    c = np.asarray(got.centers[0])
    g = x[:, :2].mean(0)
    angle = np.arctan2(c[:, 1] - g[1], c[:, 0] - g[0])
    assert (np.diff(angle) > 0).all(), angle


@pytest.mark.parametrize("name", list(SETS))
def test_quality_against_best_of_10_kmeans(name):
    """What holds for one seeded run with greedy k-means++ and 15 iterations, over 10 seeds: the
    median is within 5% of a standard best-of-10 for k <= 4 and within 20% for k = 8 (45 points in
    8 groups has many near-equal local minima), and the best of our 10 seeds is within 2%."""
    rng = np.random.default_rng(7)
    x = SETS[name](rng)
    keys = jax.random.split(jax.random.PRNGKey(0), 10)
    for k in (2, 4, 8):
        ref = best_of_10_np(x, k, rng)
        ratio = np.asarray(KM_SEEDS(keys, x, ALL, k, ITERS).inertia) / ref
        assert np.median(ratio) <= (1.05 if k <= 4 else 1.20), (k, ratio)
        assert ratio.min() <= 1.02, (k, ratio)


@pytest.mark.parametrize("name", list(SETS))
def test_one_call_with_n_init_is_within_2_percent_of_best_of_10(name):
    """kmeans(..., n_init=10) is a best-of-10 K-means in one call: within 2 % of the NumPy
    best-of-10 for k = 2, 4, 8."""
    rng = np.random.default_rng(7)
    x = SETS[name](rng)
    for k in (2, 4, 8):
        ref = best_of_10_np(x, k, rng)
        got = KM_N10(jax.random.PRNGKey(0), x, ALL, k, ITERS)
        assert float(got.inertia) <= 1.02 * ref, (k, float(got.inertia) / ref)
        assert bool(got.alive.all()) and int(got.labels.min()) == 0


def test_masked_points_take_no_part():
    rng = np.random.default_rng(0)
    x = blobs(rng)
    mask = ALL.copy()
    mask[::6] = False
    key = jax.random.PRNGKey(2)
    base = KM(key, x, mask, k=4, iters=ITERS)
    assert (np.asarray(base.labels)[~mask] == -1).all()
    assert (np.asarray(base.labels)[mask] >= 0).all()
    for junk in (np.nan, np.inf, -1e30, 1e3):
        y = x.copy()
        y[~mask] = junk
        got = KM(key, y, mask, k=4, iters=ITERS)
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(base), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # The same as clustering the alive points alone, from the same centers.
    c0 = np.asarray(base.centers)
    full = KM(None, x, mask, k=4, iters=ITERS, init_centers=c0)
    alone = KM(None, x[mask], np.ones(mask.sum(), bool), k=4, iters=ITERS, init_centers=c0)
    np.testing.assert_array_equal(np.asarray(full.labels)[mask], np.asarray(alone.labels))
    np.testing.assert_allclose(np.asarray(full.centers), np.asarray(alone.centers), atol=1e-6)


def _finite(c: Clusters):
    assert np.isfinite(np.asarray(c.centers)).all() and np.isfinite(float(c.inertia))


def test_fewer_alive_points_than_k():
    x = blobs(np.random.default_rng(1))
    mask = np.zeros(N, bool)
    mask[[4, 30]] = True
    x[~mask] = np.nan
    for c in (KM(jax.random.PRNGKey(0), x, mask, k=4, iters=ITERS),
              KM(None, x, mask, k=4, iters=ITERS, init_centers=np.full((4, 2), 100.0))):
        _finite(c)
        assert np.asarray(c.alive).sum() == 2
        lab = np.asarray(c.labels)
        assert sorted(lab[mask]) == sorted(np.flatnonzero(np.asarray(c.alive)))  # one point per cluster
        assert float(c.inertia) == 0.0
        # Empty clusters sit at the alive centroid (inside the hull), alive ones on their point.
        centers = np.asarray(c.centers)
        np.testing.assert_allclose(centers[~np.asarray(c.alive)], np.broadcast_to(x[mask].mean(0), (2, 2)),
                                   atol=1e-5)
        np.testing.assert_allclose(centers[lab[mask]], x[mask], atol=1e-6)
    cold = KM(jax.random.PRNGKey(0), x, mask, k=4, iters=ITERS)
    assert np.asarray(cold.alive).tolist() == [True, True, False, False]  # cold start: empty ones last


def test_zero_alive_points():
    x = np.full((N, 2), np.nan, np.float32)
    mask = np.zeros(N, bool)
    for c in (KM(jax.random.PRNGKey(0), x, mask, k=4, iters=ITERS),
              KM(None, x, mask, k=4, iters=ITERS, init_centers=np.ones((4, 2)))):
        _finite(c)
        assert (np.asarray(c.labels) == -1).all() and not np.asarray(c.alive).any()
        assert float(c.inertia) == 0.0


def test_empty_cluster_is_reseeded_at_farthest_point():
    x = blobs(np.random.default_rng(2))
    good = np.asarray(KM(jax.random.PRNGKey(0), x, ALL, k=4, iters=ITERS).centers)
    init = good.copy()
    init[2] = (500.0, -500.0)  # nearest to no point: empty after the first assignment
    c = KM(None, x, ALL, k=4, iters=ITERS, init_centers=init)
    assert bool(c.alive.all())
    _finite(c)
    lo, hi = x.min(0), x.max(0)
    assert ((np.asarray(c.centers) >= lo) & (np.asarray(c.centers) <= hi)).all()
    # One iteration: the first assignment re-seeds cluster 2 exactly at the point farthest from its
    # center, taken out of its donor cluster.
    one = KM(None, x, ALL, k=4, iters=1, init_centers=init)
    d2 = ((x[:, None].astype(np.float64) - init[None]) ** 2).sum(-1)
    d2[:, 2] = np.inf
    far = int(d2.min(1).argmax())
    assert int(one.labels[far]) == 2
    # Several far centers: at most one re-seed per assignment, so all are back within a few iterations.
    init[1] = init[3] = (-500.0, 500.0)
    assert bool(KM(None, x, ALL, k=4, iters=ITERS, init_centers=init).alive.all())


def test_warm_start_keeps_identity_of_a_moving_army():
    rng = np.random.default_rng(5)
    x = blobs(rng, n_blobs=4)
    c = KM(jax.random.PRNGKey(0), x, ALL, k=4, iters=ITERS)
    labels0 = np.asarray(c.labels)
    for _ in range(20):
        x = x + np.float32([0.6, 0.3]) + rng.normal(0, 0.1, x.shape).astype(np.float32)
        c = KM(None, x, ALL, k=4, iters=ITERS, init_centers=c.centers)
        np.testing.assert_array_equal(np.asarray(c.labels), labels0)


@pytest.mark.parametrize("name", list(SETS))
def test_cold_start_canonical_angle_order(name):
    x = SETS[name](np.random.default_rng(4))
    c = KM(jax.random.PRNGKey(3), x, ALL, k=4, iters=ITERS)
    g = x.mean(0)
    centers = np.asarray(c.centers)
    angle = np.arctan2(centers[:, 1] - g[1], centers[:, 0] - g[0])
    assert (np.diff(angle) > 0).all(), angle
    # Relabelled consistently: each center is the mean of its points.
    lab = np.asarray(c.labels)
    np.testing.assert_allclose(centers, np.stack([x[lab == j].mean(0) for j in range(4)]), atol=1e-4)
    # A warm start from the shuffled centers keeps the shuffled order.
    perm = [2, 0, 3, 1]
    w = KM(None, x, ALL, k=4, iters=ITERS, init_centers=centers[perm])
    np.testing.assert_allclose(np.asarray(w.centers), centers[perm], atol=1e-5)


def _battles(b=4):
    rng = np.random.default_rng(9)
    x = np.stack([SETS[n](rng) for n in ["blobs", "arc", "line", "blobs"][:b]])
    mask = rng.random((b, N)) < 0.85
    x[~mask] = np.nan
    return jax.random.split(jax.random.PRNGKey(4), b), x, mask


def test_jit_matches_eager():
    keys, x, mask = _battles(1)
    eager = kmeans(keys[0], x[0], mask[0], 4, ITERS)
    jitted = KM(keys[0], x[0], mask[0], k=4, iters=ITERS)
    np.testing.assert_array_equal(np.asarray(eager.labels), np.asarray(jitted.labels))
    np.testing.assert_array_equal(np.asarray(eager.alive), np.asarray(jitted.alive))
    np.testing.assert_allclose(np.asarray(eager.centers), np.asarray(jitted.centers), atol=1e-5)
    np.testing.assert_allclose(float(eager.inertia), float(jitted.inertia), rtol=1e-5)


def test_vmap_matches_per_battle():
    keys, x, mask = _battles()
    cold = KM_BATCH(keys, x, mask, 4, ITERS)
    warm = KM_BATCH_WARM(keys, x, mask, 4, ITERS, cold.centers)
    for i in range(len(keys)):
        one = KM(keys[i], x[i], mask[i], k=4, iters=ITERS)
        one_warm = KM(None, x[i], mask[i], k=4, iters=ITERS, init_centers=cold.centers[i])
        for batched, single in ((cold, one), (warm, one_warm)):
            np.testing.assert_array_equal(np.asarray(batched.labels[i]), np.asarray(single.labels))
            np.testing.assert_allclose(np.asarray(batched.centers[i]), np.asarray(single.centers), atol=1e-5)
            np.testing.assert_allclose(float(batched.inertia[i]), float(single.inertia), rtol=1e-5)


def test_static_arguments_are_validated():
    x = blobs(np.random.default_rng(0))
    key = jax.random.PRNGKey(0)
    for kwargs, field in (({"k": 0, "iters": 5}, "k"), ({"k": 2, "iters": 0}, "iters"),
                          ({"k": -3, "iters": 5}, "k"), ({"k": 2.5, "iters": 5}, "k")):
        with pytest.raises(ValueError, match=rf"{field} must be .*>= 1.*got"):
            kmeans(key, x, ALL, **kwargs)
    with pytest.raises(ValueError, match="k must"):
        kmeans_pp_init(key, x, ALL, 0)
    with pytest.raises(ValueError, match="init_centers"):
        kmeans(key, x, ALL, 3, 5, init_centers=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="points must have shape"):
        kmeans(key, x[:, :1], ALL, 3, 5)


def test_check_points():
    x = blobs(np.random.default_rng(0))
    mask = ALL.copy()
    mask[7] = False
    x[7] = np.nan
    check_points(x, mask)  # a masked NaN is fine
    x[8] = (np.inf, 0.0)
    with pytest.raises(ValueError, match="non-finite unmasked point.*index 8"):
        check_points(x, mask)
    with pytest.raises(ValueError, match=r"points must have shape \[N, D\] with D >= 2"):
        check_points(np.zeros((N, 1)), mask)
    check_points(np.zeros((N, 5)), mask)  # positions and three features
    with pytest.raises(ValueError, match=r"mask must have shape \[N\]"):
        check_points(np.zeros((N, 2)), mask[:-1])


def test_two_level_sampling_is_the_inverse_cdf():
    from marl_cluster.control.kmeans import _sample

    rng = np.random.default_rng(0)
    u = np.linspace(0, 1, 4001, endpoint=False).astype(np.float32)
    for n in (1, 7, N):
        w = rng.random(n).astype(np.float32) * (rng.random(n) < 0.7)
        w[0] += 0.1
        got = np.asarray(_sample(jnp.asarray(w), jnp.asarray(u)))
        ref = np.searchsorted(np.cumsum(w.astype(np.float64)), u * w.astype(np.float64).sum(), side="right")
        np.testing.assert_array_equal(got, ref)
        assert (w[got] > 0).all()
