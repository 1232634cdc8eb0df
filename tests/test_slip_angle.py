"""The loop-free slip-angle solve of the turning 3-D slip phase (`_slip_angle.angle_path`) against the
independent scipy reference (`helpers.reference_solve`, DOP853 in p = I_n at rtol 1e-13) and against the
integrated path (`method="ode"`, itself checked to 1e-10 in test_slip_ode), on random turning contacts,
contacts near the stick boundary (`|q| / mu - 1` from +-1e-9 to +-1e-3, `q = A^-1 b`), near the `mu` where
the number of invariant directions changes, and the hard cases; its gradients against finite
differences; float32 against float64.

The stated accuracy is 10 x 1e-9 relative to `|I|` (and `|V-|^2 |I|` for energies) on the rows it does
not flag as hard; the flagged rows go to the integrator (`solve(..., method="angle")`, and `method="auto"` from rtol 1e-10 on).

Every batch here has `BATCH` rows (padded), so that each compiled program serves every test."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import (
    KIND,
    RESUME,
    TURN_90,
    ReferenceTooSlow,
    case_columns,
    random_approach,
    random_spd,
    random_turning_cases,
    reference_solve,
    solve_cases,
    turning_cases,
)

import jaximpact as ji
from jaximpact._restitution import RuleSpec
from jaximpact._slip_angle import AngleOptions, _sincos, angle_batch, angle_path
from jaximpact._solve import _assemble

TOL = 1e-8  # 10 x 1e-9
BATCH = 64
FIELDS = ("impulse", "p_compression", "p_min_energy", "p_end", "normal_work", "energy_change")


def _one(C, v, mu, kind, k, opts):
    res = angle_path(C, v, mu, RuleSpec(kind, k), opts)
    return _assemble(C, v, mu, res.path, 0, True), res.hard


def _batched(C, v, mu, kind, k, opts):
    # through `angle_batch` in four chunks: the same rows as `vmap(angle_path)`, one program
    res = angle_batch(C, v, mu, RuleSpec(kind, k), opts, chunk=BATCH // 4)
    sol = jax.vmap(lambda C, v, mu, path: _assemble(C, v, mu, path, 0, True))(C, v, mu, res.path)
    return sol, res.hard


@functools.cache
def _compiled(grad=False):
    if not grad:
        return jax.jit(_batched)

    def energy(C, v, mu, kind, k, opts):
        sol, _ = _one(C, v, mu, kind, k, opts)
        return sol.p_end + sol.energy_change

    return jax.jit(jax.vmap(jax.grad(energy, argnums=(0, 1, 2, 4)), in_axes=(0, 0, 0, 0, 0, None)))


def _columns(cases):
    """The cases as columns padded to the compiled batch (`BATCH` rows)."""
    columns, n = case_columns(cases)
    assert len(columns[0]) == BATCH, len(cases)
    return columns, n


def _angle(cases, dtype=jnp.float64, opts=None):
    opts = AngleOptions() if opts is None else opts
    (Cs, vs, mus, kinds, coefs), n = _columns(cases)
    sol, hard = _compiled()(
        jnp.asarray(Cs, dtype),
        jnp.asarray(vs, dtype),
        jnp.asarray(mus, dtype),
        jnp.asarray(kinds),
        jnp.asarray(coefs, dtype),
        opts,
    )
    sol = jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], sol)
    return sol, np.asarray(hard)[:n]


def _errors(sol, ref, cases):
    """Per row and field: the error relative to |I| (energies: |V-|^2 |I|)."""
    out = {}
    scale = np.linalg.norm(ref.impulse, axis=1)
    vv = np.array([float(c[1] @ c[1]) for c in cases])
    for f in FIELDS:
        d = np.abs(np.asarray(getattr(sol, f)) - np.asarray(getattr(ref, f)))
        d = d.reshape(len(cases), -1).max(axis=1)
        s = scale * vv if f in ("normal_work", "energy_change") else scale
        out[f] = d / s
    return out


def test_against_the_independent_reference():
    # with a 92-degree swirl into stick and a 3-D resumption
    cases = turning_cases(30, seed=20261213)
    sol, hard = _angle(cases)
    assert hard.sum() <= 2, hard.sum()
    checked = 0
    worst = 0.0
    for i, (C, v, mu, name, coef) in enumerate(cases):
        if hard[i]:
            continue
        try:
            ref = reference_solve(C, v, mu, name, coef, time_limit_s=20.0)
        except (ValueError, ReferenceTooSlow):
            continue
        checked += 1
        scale = np.linalg.norm(ref.impulse)
        err = np.abs(sol.impulse[i] - ref.impulse).max() / scale
        for field, r in (
            ("p_compression", ref.p1),
            ("p_min_energy", ref.p0),
            ("p_end", ref.p_end),
        ):
            err = max(err, abs(float(getattr(sol, field)[i]) - r) / scale)
        energy_scale = float(v @ v) * scale
        err = max(err, abs(float(sol.energy_change[i]) - ref.energy_change) / energy_scale)
        err = max(err, abs(float(sol.normal_work[i]) - ref.normal_work) / energy_scale)
        if np.isfinite(ref.p_stick):
            err = max(err, abs(float(sol.p_stick[i]) - ref.p_stick) / scale)
        assert err <= TOL, (i, name, err)
        worst = max(worst, err)
    assert checked >= 0.9 * len(cases)


def test_against_the_integrated_path_on_random_turning_contacts():
    cases = random_turning_cases(BATCH, seed=3)
    sol, hard = _angle(cases)
    ref = solve_cases(cases)
    assert np.all(np.asarray(ref.used_ode))
    assert hard.sum() <= 3, hard.sum()
    for f, e in _errors(sol, ref, cases).items():
        assert e[~hard].max() <= TOL, (f, e[~hard].max())
    # the stick / resumption decision agrees
    np.testing.assert_array_equal(np.isnan(sol.p_stick), np.isnan(ref.p_stick))
    np.testing.assert_array_equal(sol.stuck, ref.stuck)


def _stick_boundary_cases(seed):
    """Contacts with `|q| / mu - 1 = eps`, `q = A^-1 b`, for eps from +-1e-9 to +-1e-3: where slip
    decays at a vanishing rate along the attracting invariant direction (the batch tail of an
    integration)."""
    rng = np.random.default_rng(seed)
    names = list(KIND)
    out = []
    eps = [s * 10.0**-k for k in range(3, 10) for s in (1, -1)]
    for i, e in enumerate(eps * 3):
        C = random_spd(rng)
        q = np.linalg.solve(C[:2, :2], C[:2, 2])
        mu = float(np.linalg.norm(q) / (1.0 + e))
        out.append((C, random_approach(rng), mu, names[i % 4], 0.5))
    return out


def test_near_the_stick_boundary():
    cases = _stick_boundary_cases(seed=17)
    sol, hard = _angle(cases)
    ref = solve_cases(cases)
    assert hard.sum() <= 0.1 * len(cases), hard.sum()
    for f, e in _errors(sol, ref, cases).items():
        assert e[~hard].max() <= TOL, (f, e[~hard].max())


def _ray_count(C, mu):
    A, b = C[:2, :2], C[:2, 2]
    phi = np.linspace(0, 2 * np.pi, 20001)[:-1]
    c, s = np.cos(phi), np.sin(phi)
    h = b[1] * c - b[0] * s - mu * ((A[1, 1] - A[0, 0]) * s * c + A[0, 1] * (c * c - s * s))
    return int(np.sum(np.sign(h) != np.sign(np.roll(h, 1))))


def _ray_threshold_cases(seed):
    """Contacts with `mu` within 1e-6..1e-2 (relative) of a value where two invariant directions are
    born or die (a double zero of `h`)."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < 40:
        C = random_spd(rng)
        mus = np.geomspace(0.05, 3.0, 60)
        counts = [_ray_count(C, m) for m in mus]
        changes = [j for j in range(59) if counts[j] != counts[j + 1]]
        if not changes:
            continue
        lo, hi = mus[changes[0]], mus[changes[0] + 1]
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if _ray_count(C, mid) == counts[changes[0]] else (lo, mid)
        for d in (1e-2, -1e-2, 1e-4, -1e-4, 1e-6, -1e-6):
            out.append((C, random_approach(rng), float(lo * (1 + d)), "poisson", 0.5))
    return out[:40]


def test_near_the_mu_where_the_number_of_rays_changes():
    cases = _ray_threshold_cases(seed=5)
    sol, hard = _angle(cases)
    ref = solve_cases(cases)
    errs = _errors(sol, ref, cases)
    for f, e in errs.items():
        assert e[~hard].max() <= TOL, (f, e[~hard].max())


def test_unchanged_when_the_capture_angle_varies():
    cases = random_turning_cases(BATCH, seed=8)
    base, hard = _angle(cases)
    scale = np.linalg.norm(base.impulse, axis=1)
    for cap in (1e-5, 1e-7):
        other, hard2 = _angle(cases, opts=AngleOptions(capture=cap))
        ok = ~(hard | hard2)
        for f in ("impulse", "p_end"):
            d = np.abs(np.asarray(getattr(other, f)) - np.asarray(getattr(base, f)))
            d = d.reshape(len(cases), -1).max(axis=1) / scale
            assert d[ok].max() <= 1e-10, (cap, f, d[ok].max())


def test_default_panels_are_converged():
    # the dtype's default quadrature (float64: 12 panels of 16, placed by a pass of 4 of 8) against
    # a finer one (16 of 24, placed by 6 of 12; one program for both): measured 7e-11 on the 10,000
    # rows of the benchmark, 1.9e-10 on these; bound: a tenth of the stated accuracy, rtol 1e-9
    cases = random_turning_cases(BATCH, seed=9)
    base, hard = _angle(cases)
    scale = np.linalg.norm(base.impulse, axis=1)
    fine = AngleOptions(panels=16, nodes=24, place_panels=6, place_nodes=12)
    other, hard2 = _angle(cases, opts=fine)
    ok = ~(hard | hard2)
    assert ok.mean() >= 0.9
    for f in ("impulse", "p_end", "p_compression"):
        d = np.abs(np.asarray(getattr(other, f)) - np.asarray(getattr(base, f)))
        d = d.reshape(len(cases), -1).max(axis=1) / scale
        assert d[ok].max() <= 1e-9, (f, d[ok].max())


@pytest.mark.parametrize(
    "field, value", [("panels", 0), ("nodes", 2), ("place_nodes", 1.5), ("grid", 4)]
)
def test_angle_options_are_validated(field, value):
    with pytest.raises(ValueError, match=f"AngleOptions: {field} must be an integer"):
        AngleOptions(**{field: value})


def test_energy_never_above_its_start():
    cases = random_turning_cases(BATCH, seed=9)
    sol, hard = _angle(cases)
    vv = np.array([float(c[1] @ c[1]) for c in cases])
    dissipative = np.array([c[3] != "newton" for c in cases])
    # the energy at the compression end and at its minimum, and after every dissipative rule
    assert np.all(sol.energy_change[dissipative] <= 1e-12 * vv[dissipative])
    E0 = sol.energy_change_integral  # the path integral of Z agrees with Kelvin's Delta T
    assert np.all(np.abs(E0 - sol.energy_change) <= 1e-9 * vv)


def test_gradients_match_finite_differences():
    cases = random_turning_cases(4, seed=12)
    (Cs, vs, mus, kinds, coefs), n = _columns(cases)
    args = [jnp.asarray(x) for x in (Cs, vs, mus, kinds, coefs)]
    gC, gv, gmu, gk = (np.asarray(g) for g in _compiled(grad=True)(*args, AngleOptions()))
    assert all(np.all(np.isfinite(g)) for g in (gC, gv, gmu, gk))

    def value(Cs, vs, mus, coefs):
        sol, _ = _compiled()(Cs, vs, mus, args[3], coefs, AngleOptions())
        return np.asarray(sol.p_end + sol.energy_change)

    h = 1e-6
    for name, idx, g in (("mu", 2, gmu), ("coef", 4, gk)):
        up = list(args)
        dn = list(args)
        up[idx] = args[idx] + h
        dn[idx] = args[idx] - h
        fd = (value(up[0], up[1], up[2], up[4]) - value(dn[0], dn[1], dn[2], dn[4])) / (2 * h)
        np.testing.assert_allclose(g[:n], fd[:n], rtol=1e-5, atol=1e-6, err_msg=name)
    for comp in range(3):
        e = jnp.zeros(3).at[comp].set(h)
        fd = (
            value(args[0], args[1] + e, args[2], args[4])
            - value(args[0], args[1] - e, args[2], args[4])
        ) / (2 * h)
        np.testing.assert_allclose(gv[:n, comp], fd[:n], rtol=1e-5, atol=1e-6)
    E = jnp.zeros((3, 3)).at[0, 2].set(h).at[2, 0].set(h)
    fd = (
        value(args[0] + E, args[1], args[2], args[4])
        - value(args[0] - E, args[1], args[2], args[4])
    ) / (2 * h)
    np.testing.assert_allclose(gC[:n, 0, 2] + gC[:n, 2, 0], fd[:n], rtol=1e-5, atol=1e-6)


@pytest.mark.slow  # a program of its own (about 40 s to compile): the slow suite's
def test_forward_mode_works_with_the_defaults():
    C, v, mu, name, k = random_turning_cases(1, seed=12)[0]

    def f(mu):
        sol, _ = _one(
            jnp.asarray(C), jnp.asarray(v), mu, KIND[name], jnp.asarray(k), AngleOptions()
        )
        return sol.p_end

    primal, tangent = jax.jvp(f, (jnp.asarray(mu),), (jnp.ones(()),))
    rev = jax.grad(f)(jnp.asarray(mu))
    assert np.isfinite(float(tangent))
    np.testing.assert_allclose(float(tangent), float(rev), rtol=1e-10)


def test_float32():
    # float32 against the float64 solve: measured 1e-5 relative to |I|
    cases = random_turning_cases(BATCH, seed=3)
    s64, h64 = _angle(cases)
    s32, h32 = _angle(cases, dtype=jnp.float32)
    assert s32.impulse.dtype == np.float32
    ok = ~(h64 | h32)
    assert ok.mean() >= 0.9
    scale = np.linalg.norm(s64.impulse, axis=1)
    for f in ("impulse", "p_compression", "p_min_energy", "p_end"):
        d = np.abs(np.asarray(getattr(s32, f), float) - np.asarray(getattr(s64, f)))
        d = d.reshape(len(cases), -1).max(axis=1) / scale
        assert d[ok].max() <= 1e-4, (f, d[ok].max())


def test_solve_with_path_angle_equals_the_integrated_path():
    # the 92-degree turn into stick and the 3-D resumption: the same impulse and regime through the
    # default method at rtol 1e-9 (the slip angle) as integrated at the default rtol
    cases = [(*TURN_90, "newton", 0.6), (*RESUME, "ivanov", 0.5)]
    a = solve_cases(cases, rtol=1e-9, atol=1e-11)
    assert not np.any(a.used_ode)
    b = solve_cases(cases)
    assert np.all(a.ok) and np.all(b.ok)
    scale = np.linalg.norm(b.impulse, axis=1, keepdims=True)
    assert np.all(np.abs(a.impulse - b.impulse) <= TOL * scale), np.abs(a.impulse - b.impulse)
    np.testing.assert_array_equal(a.stuck, b.stuck)
    np.testing.assert_array_equal(a.reversed, b.reversed)
    assert a.stuck[0] and a.reversed[1]
    # one contact with a rule class, as a user calls it (its own program: concrete data, a static
    # rule): the same as the batch's row
    one = ji.solve(*TURN_90[:2], mu=TURN_90[2], rule=ji.Newton(0.6), method="angle")
    assert bool(one.ok) and bool(one.stuck)
    np.testing.assert_allclose(one.impulse, b.impulse[0], rtol=0, atol=TOL * scale[0, 0])


def test_default_method_takes_the_slip_angle_where_it_meets_rtol():
    # method="auto" from rtol 1e-10 on: the slip angle (as method="angle"), the hard rows (near the
    # mu where rays are born or die) integrated, no other; at the float64 default rtol (1e-11)
    # every turning row is integrated (the program of the test above)
    cases = _ray_threshold_cases(seed=5)[:16]
    auto = solve_cases(cases, rtol=1e-9, atol=1e-11)
    ref = solve_cases(cases)
    assert np.all(auto.ok) and np.all(ref.used_ode)
    _, hard = _angle(cases)
    np.testing.assert_array_equal(auto.used_ode, hard)  # integrated: the hard rows, no other
    assert 0 < hard.sum() < len(cases)
    scale = np.linalg.norm(ref.impulse, axis=1)
    d = np.abs(auto.impulse - ref.impulse).max(axis=1) / scale
    assert d.max() <= TOL, d.max()


@pytest.mark.slow  # the hard rows' forward-mode Jacobian through the integrator: about 90 s to compile
def test_gradients_through_the_hard_rows_match_finite_differences():
    # per-row reverse mode under vmap and forward mode of a batch loss, through the default path
    # at rtol 1e-9, on rows of which some are integrated (`_gather`'s Jacobian), against central
    # differences of the same solve
    cases = _ray_threshold_cases(seed=5)[:16]
    (Cs, vs, mus, kinds, coefs), n = _columns(cases)
    Cs, vs, mus, coefs = (jnp.asarray(x) for x in (Cs, vs, mus, coefs))
    kinds = jnp.asarray(kinds)

    def p_end(C, v, mu, kind, k):
        sol = ji.solve(C, v, mu=mu, rule=ji.RuleSpec(kind, k), throw=False, rtol=1e-9, atol=1e-11)
        return sol.p_end + sol.energy_change, sol.used_ode

    values = jax.jit(jax.vmap(p_end))
    used = np.asarray(values(Cs, vs, mus, kinds, coefs)[1])[:n]
    assert used.any() and not used.all()
    g_rev = jax.jit(jax.vmap(jax.grad(lambda *a: p_end(*a)[0], argnums=2)))(
        Cs, vs, mus, kinds, coefs
    )
    tangent = jax.jit(
        lambda m: jax.jvp(lambda m: values(Cs, vs, m, kinds, coefs)[0], (m,), (jnp.ones_like(m),))
    )(mus)[1]
    h = 1e-6
    fd = (values(Cs, vs, mus + h, kinds, coefs)[0] - values(Cs, vs, mus - h, kinds, coefs)[0]) / (
        2 * h
    )
    np.testing.assert_allclose(np.asarray(g_rev)[:n], np.asarray(fd)[:n], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(tangent)[:n], np.asarray(fd)[:n], rtol=1e-5, atol=1e-6)


# Ten programs of their own (values and gradients, both paths, both dtypes): the slow suite's.
@pytest.mark.slow
@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
@pytest.mark.parametrize(
    "name", ["grazing", "no_initial_slip", "mu_1e3", "ill_conditioned", "mass_ratio_1e6"]
)
def test_hard_cases_through_path_angle(name, dtype):
    # the hard cases of test_hard_cases: stable through method="angle" (the rows it cannot take are
    # integrated or closed form), equal to the default path, with finite gradients
    from test_hard_cases import C_ILL32, CASES

    C, v, mu = CASES[name]
    if dtype == jnp.float32 and name == "ill_conditioned":
        C = C_ILL32
    C, v, mu = jnp.asarray(C, dtype), jnp.asarray(v, dtype), jnp.asarray(mu, dtype)
    kinds = jnp.array([0, 1, 2, 3, 3])
    ks = jnp.array([0.5, 0.5, 0.5, 0.5, -0.5], dtype)

    def f(mu, kind, k, path):
        return ji.solve(C, v, mu=mu, rule=ji.RuleSpec(kind, k), throw=False, method=path)

    a = jax.vmap(lambda m, kd, k: f(m, kd, k, "angle"), in_axes=(None, 0, 0))(mu, kinds, ks)
    b = jax.vmap(lambda m, kd, k: f(m, kd, k, "auto"), in_axes=(None, 0, 0))(mu, kinds, ks)
    # every row solved as on the default path: successful, or (Ivanov's eta < 0 on these contacts)
    # the rule's end in compression, `still_approaching`, which is an outcome, not a failure
    approaching = int(ji.Status.still_approaching._value)  # pyright: ignore
    codes = np.asarray(a.status_code)
    np.testing.assert_array_equal(codes, np.asarray(b.status_code))
    assert np.all(np.asarray(a.ok) | (codes == approaching)), codes
    scale = np.linalg.norm(np.asarray(b.impulse, float), axis=1)
    tol = TOL if dtype == jnp.float64 else 1e-4
    d = np.abs(np.asarray(a.impulse, float) - np.asarray(b.impulse, float)).max(axis=1) / scale
    assert d.max() <= tol, d.max()
    g = jax.vmap(
        jax.grad(lambda m, kd, k: f(m, kd, k, "angle").energy_change, argnums=(0, 2)),
        in_axes=(None, 0, 0),
    )(mu, kinds, ks)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in g)


def test_the_other_zeros_of_h_are_the_quartics_other_roots():
    # `_deflated` divides `z^2 h(z)` by its two rays' roots in real arithmetic: the other two roots,
    # as (arg z, ln |z|), against numpy's roots of the quartic (module docstring of _deflated)
    from jaximpact._slip_angle import _deflated

    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(40):
        C = random_spd(rng)
        A, b, mu = C[:2, :2], C[:2, 2], float(rng.uniform(0.1, 1.5))
        a1 = 0.5 * (b[1] + 1j * b[0])
        a2 = -mu * (0.5 * A[0, 1] - 0.25j * (A[1, 1] - A[0, 0]))
        roots = np.roots([a2, a1, 0.0, np.conj(a1), np.conj(a2)])
        on_circle = np.abs(np.abs(roots) - 1.0) < 1e-9
        if on_circle.sum() < 2:
            continue
        ring = roots[on_circle]
        za, zb = ring[0], ring[1]
        others = np.delete(roots, np.flatnonzero(on_circle)[:2])
        pa, pb = np.angle(za), np.angle(zb)
        trig = tuple(
            jnp.asarray(x)
            for x in (
                np.cos(pa),
                np.sin(pa),
                np.cos(pb),
                np.sin(pb),
                np.cos(0.5 * (pa + pb)),
                np.sin(0.5 * (pa + pb)),
            )
        )
        _, zs = _deflated(trig, jnp.asarray(A), jnp.asarray(b), jnp.asarray(mu))
        got = np.array([np.exp(float(lr) + 1j * float(ang)) for ang, lr, ok in zs])
        assert all(bool(ok) for _, _, ok in zs)
        for z in others:
            assert np.min(np.abs(got - z)) <= 1e-8 * max(1.0, abs(z)), (got, others)
        checked += 1
    assert checked >= 20


def test_sincos_is_as_accurate_as_the_library_routines():
    # `_sincos` (argument reduction and Taylor polynomials, module section "Sines and cosines"):
    # within a few ulps of numpy's correctly rounded float64 sine and cosine, relative near zero,
    # and its derivative the cosine, in float64 and float32
    x = np.concatenate(
        [
            np.linspace(-40.0, 40.0, 20001),
            np.geomspace(1e-30, 1.0, 200),
            -np.geomspace(1e-30, 1.0, 200),
            0.25 * np.pi * np.arange(-40, 41),
        ]
    )
    f = jax.jit(jax.vmap(lambda x: (*_sincos(x), jax.grad(lambda y: _sincos(y)[0])(x))))
    for dtype in (np.float64, np.float32):
        xd = x.astype(dtype)
        s, c, ds = (np.asarray(y, np.float64) for y in f(jnp.asarray(xd)))
        xs = xd.astype(np.float64)
        eps = np.finfo(dtype).eps
        assert np.abs(s - np.sin(xs)).max() <= 2 * eps
        assert np.abs(c - np.cos(xs)).max() <= 2 * eps
        assert np.abs(ds - np.cos(xs)).max() <= 2 * eps
        small = (np.abs(xs) < 0.5) & (xs != 0)
        rel = np.abs(s - np.sin(xs))[small] / np.abs(np.sin(xs[small]))
        assert rel.max() <= 2 * eps
