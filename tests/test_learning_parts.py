"""Parts of the PPO learner that have a closed-form truth: running input moments (against numpy
over all samples, for any batch split), the squashed policy's entropy (against quadrature of the
density of tanh(u)), and the annealed learning rate."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate, stats

from tamarl_jax.algos import networks as nets
from tamarl_jax.algos.on_policy import MAPPOConfig
from tamarl_jax.algos.on_policy import optimizer as _optimizer
from tamarl_jax.algos.obs_norm import RunningMoments


@settings(max_examples=25, deadline=None)
@given(st.lists(st.integers(1, 7), min_size=1, max_size=5), st.integers(0, 10_000))
def test_running_moments_equal_numpy_over_all_samples_for_any_split(sizes, seed):
    rng = np.random.default_rng(seed)
    batches = [rng.normal(3.0, 2.0, (n, 4)) * np.array([1.0, 0.1, 10.0, 1.0]) for n in sizes]
    m = RunningMoments.init(4)
    for b in batches:
        m = m.update(jnp.asarray(b, jnp.float32))
    allx = np.concatenate(batches)
    np.testing.assert_allclose(float(m.count), len(allx))
    np.testing.assert_allclose(np.asarray(m.mean), allx.mean(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(m.var), allx.var(0), rtol=1e-4, atol=1e-5)


def test_normalize_divides_by_the_std_floored_at_std_min_and_is_identity_before_data():
    x = jnp.array([[1.0, 5.0, 2.0], [3.0, 5.0, 2.02]])
    fresh = RunningMoments.init(3, std_min=0.05)
    np.testing.assert_array_equal(np.asarray(fresh.normalize(x)), np.asarray(x))
    m = fresh.update(x)
    y = np.asarray(m.normalize(jnp.array([2.0, 6.0, 2.11])))
    # column stds 1, 0 (floored to 0.05) and 0.01 (floored to 0.05)
    np.testing.assert_allclose(y, [0.0, 1.0 / 0.05, (2.11 - 2.01) / 0.05], rtol=1e-4)


def _tanh_gaussian_entropy(mu, sigma):
    """-int p(a) log p(a) da over (-1, 1) for a = tanh(u), u ~ N(mu, sigma), by quadrature in a."""
    def density(a):
        return stats.norm.pdf(np.arctanh(a), mu, sigma) / (1 - a * a)

    def integrand(a):
        p = density(a)
        return -p * np.log(p) if p > 0 else 0.0

    return integrate.quad(integrand, -1 + 1e-12, 1 - 1e-12, limit=400, points=[np.tanh(mu)])[0]


def test_squashed_entropy_estimate_matches_quadrature_and_its_gradient():
    """Averaged over samples from the policy, the estimate equals the entropy of tanh(u) (closed
    form Gaussian part + the log-det part), and its derivative in log_std that of the quadrature
    (central difference), including where a wider Gaussian only saturates tanh (entropy falls)."""
    n = 200_000
    eps = jax.random.normal(jax.random.PRNGKey(0), (n, 1))
    for mu, log_std in ((0.3, -0.5), (0.0, 1.0), (1.2, 0.3)):
        mean = jnp.full((n, 1), mu)

        def estimate(ls):
            # the stored samples u are data; the gradient flows through the re-expressed noise
            u = jax.lax.stop_gradient(mean + jnp.exp(ls) * eps)
            return jnp.mean(nets.squashed_entropy(mean, jnp.reshape(ls, (1,)), u))

        value, grad = jax.value_and_grad(estimate)(jnp.float32(log_std))
        np.testing.assert_allclose(float(value), _tanh_gaussian_entropy(mu, np.exp(log_std)), atol=0.01)
        h = 1e-3
        d_truth = (_tanh_gaussian_entropy(mu, np.exp(log_std + h))
                   - _tanh_gaussian_entropy(mu, np.exp(log_std - h))) / (2 * h)
        np.testing.assert_allclose(float(grad), d_truth, atol=0.02)
    # at log_std 1 the squashed entropy falls with the width; the pre-squash one always rises
    assert _tanh_gaussian_entropy(0.0, np.exp(1.1)) < _tanh_gaussian_entropy(0.0, np.exp(1.0))


def test_linear_learning_rate_reaches_zero_after_the_planned_steps():
    cfg = MAPPOConfig(lr=1e-2, lr_schedule="linear", num_updates=3, epochs=2, max_grad_norm=1e9)
    tx = _optimizer(cfg, n_minibatches=5)  # 3 * 2 * 5 = 30 Adam steps
    p = {"w": jnp.zeros(())}
    s = tx.init(p)
    steps = []
    for _ in range(31):
        upd, s = tx.update({"w": jnp.ones(())}, s, p)
        steps.append(-float(upd["w"]))
    # Adam's first steps of a constant gradient are lr itself: lr (1 - k / 30)
    np.testing.assert_allclose(steps[:30], 1e-2 * (1 - np.arange(30) / 30), rtol=1e-3, atol=1e-9)
    assert steps[30] == 0.0
    const = _optimizer(MAPPOConfig(lr=1e-2, max_grad_norm=1e9), 5)
    upd, _ = const.update({"w": jnp.ones(())}, const.init(p), p)
    np.testing.assert_allclose(-float(upd["w"]), 1e-2, rtol=1e-4)
