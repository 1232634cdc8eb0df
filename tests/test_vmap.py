"""`jax.vmap` over C, v_minus, mu and the rule's coefficient equals solving one contact at a time;
bad rows get their own status on the integrated path too."""

import jax
import jax.numpy as jnp
import numpy as np
from helpers import random_approach, random_spd

import jaximpact as ji


def test_vmap_planar_equals_loop():
    rng = np.random.default_rng(0)
    Cs = np.stack([random_spd(rng, dim=2) for _ in range(16)])
    vs = np.stack([random_approach(rng, dim=2) for _ in range(16)])
    mus = rng.uniform(0, 1.5, 16)
    ks = rng.uniform(0, 1, 16)
    batch = jax.vmap(lambda C, v, mu, k: ji.solve(C, v, mu=mu, rule=ji.Poisson(k)))(Cs, vs, mus, ks)
    for i in range(0, 16, 5):
        one = ji.solve(Cs[i], vs[i], mu=mus[i], rule=ji.Poisson(ks[i]))
        np.testing.assert_allclose(batch.impulse[i], one.impulse, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(
            batch.coefficients.ivanov[i], one.coefficients.ivanov, rtol=1e-13
        )


def test_vmap_3d_mixed_rules_and_bad_rows():
    rng = np.random.default_rng(1)
    n = 12
    Cs = np.stack([random_spd(rng) for _ in range(n)])
    vs = np.stack([random_approach(rng) for _ in range(n)])
    mus = rng.uniform(0.2, 1.2, n)
    kinds = np.arange(n) % 4
    ks = rng.uniform(0.1, 0.9, n)
    vs[3, 0] = np.nan  # a bad row inside the integrated batch
    mus[7] = -0.5
    f = jax.vmap(
        lambda C, v, mu, kind, k: ji.solve(C, v, mu=mu, rule=ji.RuleSpec(kind, k), throw=False)
    )
    out = f(Cs, vs, mus, kinds, ks)
    names = [ji.status_name(c) for c in np.asarray(out.status_code)]
    assert names[3] == "nonfinite_input" and names[7] == "negative_mu"
    assert all(nm == "successful" for i, nm in enumerate(names) if i not in (3, 7))
    # rows of one rule (Newton's, kinds[i] = 0), so that the single solves share one program
    for i in (0, 4, 8):
        one = ji.solve(Cs[i], vs[i], mu=mus[i], rule=ji.Newton(ks[i]))
        # batched arithmetic is not bit-identical and steers the adaptive steps slightly
        # differently: both agree with the truth to 10 x rtol (1e-10 of |I|)
        scale = float(np.linalg.norm(one.impulse))
        np.testing.assert_allclose(out.impulse[i], one.impulse, rtol=0, atol=1e-10 * scale)
    assert int(np.asarray(out.num_steps)[3]) == 0


def test_jit_of_vmap_float32():
    rng = np.random.default_rng(2)
    Cs = jnp.asarray(np.stack([random_spd(rng, dim=2) for _ in range(8)]), jnp.float32)
    vs = jnp.asarray(np.stack([random_approach(rng, dim=2) for _ in range(8)]), jnp.float32)
    f = jax.jit(
        jax.vmap(lambda C, v: ji.solve(C, v, mu=jnp.float32(0.4), rule=ji.Ivanov(jnp.float32(0.6))))
    )
    out = f(Cs, vs)
    assert out.impulse.dtype == jnp.float32
    ref = jax.vmap(lambda C, v: ji.solve(C, v, mu=0.4, rule=ji.Ivanov(0.6)))(
        Cs.astype(jnp.float64), vs.astype(jnp.float64)
    )
    np.testing.assert_allclose(out.impulse, ref.impulse, rtol=1e-5, atol=1e-6)
