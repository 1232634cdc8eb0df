"""Exact gradients of `solve` and of the sphere observables, checked against finite differences.

Every float field of the `Solution` (impulse, v_plus, the energy change both ways, the normal work,
the milestones `p_*` and the four equivalent coefficients) and every observable of `sphere_rebound`
is differentiated with respect to `mu`, the rule's coefficient, `v_minus` and `C` (for the sphere:
angle, speed, spin, radius, mass, inertia), in forward mode (`jax.jacfwd`) and in reverse mode
(`jax.jacrev`, i.e. `jax.grad` of each output), on every path:

- planar closed form: slip throughout, slip then stick, slip then reversal (relative error <= 1e-6,
  128 random cases, all four rules);
- the 3-D integrated path (diffrax with events; the event impulses depend on the parameters and that
  dependence is part of the gradient): turning slip throughout, then stick, then resumed slip
  (relative error <= 1e-4, 32 random cases, all four rules);
- the sphere observables on the planar closed form (<= 1e-6, 100 random cases, all four rules).

At a regime switch (stick exactly at the end; stick exactly at the end of compression) the gradient
is finite and equals one of the one-sided derivatives; no gradient is NaN, including `V_tau- = 0`,
`mu = 0` and grazing impacts.

Cost. The batched derivatives run eagerly around `solve`'s compiled function: each transformation
(jvp, vjp, plain values) of each contact dimension and rule class is compiled once (a rule class is
static in `solve`, so that only its own end is built), except on the integrated 3-D path, whose
programs are the costliest: there every rule is one batch with the rule's kind as data
(`RuleSpec`), one forward-mode and one reverse-mode program in all. The calls of each program have
one batch size (`ROWS`, `ROWS_3D_RULES`, `ROWS_3D_REVERSE`), so that nothing is compiled twice.
Finite differences reuse the forward call: the nominal case and its stencil points are rows of one
batch, and the values come back as the auxiliary output of `jax.jacfwd`.
"""

import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaximpact import Ivanov, Newton, Poisson, RuleSpec, solve, sphere_rebound
from jaximpact._restitution import RULE_KINDS
from jaximpact._solution import SCALAR_FIELDS, STATUS_NAMES

jax.config.update("jax_enable_x64", True)

from helpers import RESUME, ROD_C, ROD_V, RULE_CLASSES as RULES, random_approach, random_spd  # noqa: E402

FIELDS = tuple(f for f in SCALAR_FIELDS if f not in ("stuck", "reversed"))  # the float ones
COEFFICIENTS = ("newton", "poisson", "stronge", "ivanov")
ROWS = (
    480  # every batched planar call has this many rows (padded): each transformation compiles once
)
ROWS_3D = 192  # random candidates per rule on the integrated 3-D path (8 chosen: 184 stencil rows)
# The integrated path's forward-mode checks take every rule in one batch, the rule's kind as data
# (`RuleSpec`): one compiled program instead of one per rule class.
ROWS_3D_RULES = len(RULES) * ROWS_3D
# The integrated path's reverse-mode check: the 32 chosen cases and the 5 rows of
# `never_nan_rows_3d`, padded to 40. Reverse mode runs one adaptive solve per output and row, so
# these rows are not padded to `ROWS_3D`.
ROWS_3D_REVERSE = 40
# The integrated path: Tsit5 compiles faster than the float64 default (Dopri8); the gradient code is
# the same. The stiff solver is not built (these contacts are well conditioned).
ODE_OPTIONS = dict(solver=dfx.Tsit5(), stiff_solver=None)


def output_names(dim):
    comps = ("t", "n") if dim == 2 else ("t1", "t2", "n")
    names = [f"impulse_{c}" for c in comps] + [f"v_plus_{c}" for c in comps]
    return names + list(FIELDS) + [f"coefficient_{c}" for c in COEFFICIENTS]


def unpack(theta, dim):
    """theta = (mu, coefficient, v_minus, upper triangle of C)."""
    mu, k = theta[0], theta[1]
    v = theta[2 : 2 + dim]
    iu = np.triu_indices(dim)
    C = jnp.zeros((dim, dim), theta.dtype).at[iu].set(theta[2 + dim :])
    return mu, k, v, C + jnp.triu(C, 1).T


def pack(mu, k, v, C):
    C = np.asarray(C)
    return np.concatenate([[mu, k], v, C[np.triu_indices(len(v))]])


def flat_outputs(sol):
    """Every float field of a Solution as one vector (p_stick: 0 where slip does not stop)."""
    p_stick = jnp.where(jnp.isfinite(sol.p_stick), sol.p_stick, 0.0)
    scalars = [getattr(sol, f) for f in FIELDS[:-1]] + [p_stick]
    scalars += [getattr(sol.coefficients, c) for c in COEFFICIENTS]
    return jnp.concatenate([sol.impulse, sol.v_plus, jnp.stack(scalars)])


def flags(sol):
    """The regime of a solution: stuck, reversed, slip stopped before the end, integrated, solved
    (a success, or still_approaching: Ivanov's eta < 0 ending in compression, whose values and
    gradients are the formula's)."""
    solved = sol.ok | (sol.status_code == STATUS_NAMES.index("still_approaching"))
    return jnp.stack(
        [sol.stuck, sol.reversed, jnp.isfinite(sol.p_stick), sol.used_ode, solved]
    ).astype(jnp.float64)


def contact_fn(rule_cls, dim, **options):
    """`f(theta)` (the rule class `rule_cls`), or with `rule_cls=None` `f(theta, kind)`: the rule as
    data (`RuleSpec`), so that one program serves every rule."""

    def f(theta, *kind):
        mu, k, v, C = unpack(theta, dim)
        rule = rule_cls(k) if rule_cls is not None else RuleSpec(kind[0], k)
        sol = solve(C, v, mu=mu, rule=rule, throw=False, **options)
        return flat_outputs(sol), flags(sol)

    return f


def pad_rows(X, rows=None):
    X = np.asarray(X)
    n = len(X)
    if rows is None:
        rows = ROWS if X.shape[1] == 7 else ROWS_3D
    assert n <= rows, n
    return jnp.asarray(np.concatenate([X, np.repeat(X[-1:], rows - n, axis=0)])), n


def pad_kinds(kinds, rows):
    """Each row's rule kind (int32), padded as `pad_rows` pads the rows."""
    return pad_rows(np.asarray(kinds, np.int32)[:, None], rows)[0][:, 0]


def forward(f, X, kinds=None):
    """`jax.jacfwd` of f at every row of X, with f's value and flags (one eager batched call);
    `kinds`: each row's rule kind (for `contact_fn(None, ...)`)."""
    rows = None if kinds is None else ROWS_3D_RULES
    Xp, n = pad_rows(np.asarray(X, float), rows)
    extra = () if kinds is None else (pad_kinds(kinds, rows),)

    def g(theta, *kind):
        out, fl = f(theta, *kind)
        return out, (out, fl)

    J, (values, fl) = jax.vmap(jax.jacfwd(g, has_aux=True))(Xp, *extra)
    return np.asarray(J)[:n], np.asarray(values)[:n], np.asarray(fl)[:n]


def reverse(f, X, kinds=None):
    """`jax.jacrev` (reverse mode: one vjp per output) of f at every row of X (`kinds`: as for
    `forward`; 3-D rows are padded to `ROWS_3D_REVERSE`)."""
    X = np.asarray(X, float)
    Xp, n = pad_rows(X, ROWS if X.shape[1] == 7 else ROWS_3D_REVERSE)
    extra = () if kinds is None else (pad_kinds(kinds, len(Xp)),)
    J = jax.vmap(jax.jacrev(lambda t, *kind: f(t, *kind)[0]))(Xp, *extra)
    return np.asarray(J)[:n]


def steps_for(T, h):
    return h * np.maximum(1.0, np.abs(T))


def stencil(T, h):
    """Rows: each case, then case + h_j e_j for every j, then case - h_j e_j."""
    T = np.asarray(T, float)
    N, P = T.shape
    E = np.eye(P)[None] * steps_for(T, h)[:, None, :]
    return np.concatenate([T[:, None], T[:, None] + E, T[:, None] - E], axis=1).reshape(-1, P)


def central_differences(values, T, h):
    N, P = np.asarray(T).shape
    V = values.reshape(N, 2 * P + 1, -1)
    d = (V[:, 1 : P + 1] - V[:, P + 1 :]) / (2 * steps_for(T, h))[:, :, None]
    return d.transpose(0, 2, 1)  # (case, output, parameter)


def relative_error(J, J_ref):
    """Per case and output: max over parameters of |J - J_ref|, relative to that output's gradient
    (floored at 1e-3 of the case's largest entry, for outputs that are identically ~0)."""
    row = np.max(np.abs(J_ref), axis=-1)
    case = np.max(np.abs(J_ref), axis=(1, 2))[:, None]
    return np.max(np.abs(J - J_ref), axis=-1) / np.maximum(np.maximum(row, 1e-3 * case), 1e-300)


def report(err, names, what):
    i, j = np.unravel_index(np.argmax(err), err.shape)
    return f"{what}: worst relative error {err[i, j]:.3g} (case {i}, output {names[j]})"


def assert_gradients(J_fwd, J_rev, J_fd, names, rtol):
    assert np.all(np.isfinite(J_fwd)) and np.all(np.isfinite(J_rev))
    # forward and reverse mode agree to rounding
    e_modes = relative_error(J_rev, J_fwd)
    assert np.max(e_modes) <= 1e-9, report(e_modes, names, "reverse vs forward")
    e_fwd = relative_error(J_fwd, J_fd)
    assert np.max(e_fwd) <= rtol, report(e_fwd, names, "forward mode vs finite differences")
    e_rev = relative_error(J_rev, J_fd)
    assert np.max(e_rev) <= rtol, report(e_rev, names, "reverse mode vs finite differences")


# --------------------------------------------------------------------------------------------------
# Random contacts away from regime switches


def random_coefficient(rng, rule_cls):
    if rule_cls is Ivanov:
        k = rng.uniform(-0.9, 0.95)
        return k if abs(k) > 0.05 else 0.5
    return rng.uniform(0.05, 0.95)


def random_planar_cases(rng, rule_cls, n):
    cases = []
    for _ in range(n):
        C = random_spd(rng, 2)
        v = random_approach(rng, 2)
        mu = float(np.exp(rng.uniform(np.log(0.05), np.log(2.0))))
        cases.append(pack(mu, random_coefficient(rng, rule_cls), v, C))
    return np.array(cases)


def planar_stop(theta):
    """Where the initial slip of a planar contact would stop, on the path extended past the end
    (inf if it never does), and the margin of the stick condition |K^-1 c| <= mu."""
    mu, _, vt, _, K, c, _ = theta
    theta_t = np.sign(vt)
    rate = (K * -mu * theta_t + c) * theta_t
    stop = abs(vt) / -rate if rate < 0 else np.inf
    return stop, abs(abs(c / K) - mu) / mu


def away_from_switches(theta, values, fl, names, margin):
    """No milestone within `margin` (relative to I2) of where slip stops; the stick condition not
    within `margin` of equality; initial slip not small; the regime the same at every stencil
    point (fl: flags of the case's stencil rows)."""
    out = dict(zip(names, values[0]))
    p2 = out["p_end"]
    if not np.all(fl == fl[0]) or not np.all(fl[:, 4] == 1):
        return False
    stop, stick_margin = planar_stop(theta)
    if abs(theta[2]) < margin * np.hypot(theta[2], theta[3]) or stick_margin < margin:
        return False
    if np.isfinite(stop):
        for p in (out["p_compression"], out["p_min_energy"], p2):
            if abs(stop - p) < margin * p2:
                return False
    return True


def stratified(indices, regimes, n):
    """`n` of `indices`, drawn in turn from each regime (rows of `regimes`) so that rare paths (slip
    reversal) are represented."""
    groups = {}
    for i in indices:
        groups.setdefault(tuple(regimes[i]), []).append(i)
    chosen = []
    while len(chosen) < n and any(groups.values()):
        for key in sorted(groups):
            if groups[key] and len(chosen) < n:
                chosen.append(groups[key].pop(0))
    assert len(chosen) == n, f"only {len(chosen)} usable random cases"
    return sorted(chosen)


def select_planar(rng, rule_cls, n, margin=1e-2, h=1e-5):
    """`n` random planar contacts away from switches (screened at the nominal values of `ROWS`
    candidates), the forward-mode Jacobians at them and the values at their stencil points."""
    f = contact_fn(rule_cls, 2)
    names = output_names(2)
    candidates = random_planar_cases(rng, rule_cls, ROWS)
    _, values, fl = forward(f, candidates)
    keep = [
        i
        for i in range(len(candidates))
        if away_from_switches(candidates[i], values[i : i + 1], fl[i : i + 1], names, margin)
    ]
    keep = stratified(keep, fl[:, :3], n)
    T = candidates[keep]
    J, values, fl = forward(f, stencil(T, h))
    P = T.shape[1]
    fl = fl.reshape(n, 2 * P + 1, -1)
    # the regime is the same at every stencil point
    assert np.all(fl == fl[:, :1]), "a stencil crosses a regime switch"
    return T, fl[:, 0], J.reshape(n, 2 * P + 1, -1, P)[:, 0], values


# --------------------------------------------------------------------------------------------------
# Planar closed form: 4 rules x 32 cases


@pytest.mark.parametrize("rule_cls", RULES, ids=lambda r: r.name)
def test_planar_closed_form_gradients(rule_cls):
    rng = np.random.default_rng(100 + RULES.index(rule_cls))
    h = 1e-5
    T, regime, J_fwd, values = select_planar(rng, rule_cls, 32, h=h)
    # every planar path is represented: slip throughout, stick, reversal
    stuck, reversed_, stopped = regime[:, 0] == 1, regime[:, 1] == 1, regime[:, 2] == 1
    assert np.sum(~stopped) >= 3 and np.sum(stuck) >= 3 and np.sum(reversed_) >= 2, regime
    assert not np.any(regime[:, 3]), "the planar closed form never integrates"
    J_rev = reverse(contact_fn(rule_cls, 2), T)
    J_fd = central_differences(values, T, h)
    assert_gradients(J_fwd, J_rev, J_fd, output_names(2), rtol=1e-6)


def test_reverse_mode_on_the_papers_rod():
    # Section 3.2: the rod, mu = 1, e = 0.8: I2 = 27/35 (the collision ends in stick). Reverse mode
    # (jax.jacrev: jax.grad of each output) against central differences.
    theta = pack(1.0, 0.8, ROD_V, ROD_C)
    f = contact_fn(Newton, 2)
    J_rev = reverse(f, theta[None])
    h = 1e-6
    J_fwd, values, _ = forward(f, stencil(theta[None], h))
    assert dict(zip(output_names(2), values[0]))["p_end"] == pytest.approx(27 / 35, rel=1e-12)
    J_fd = central_differences(values, theta[None], h)
    e = relative_error(J_rev, J_fd)
    assert np.max(e) <= 1e-6, report(e, output_names(2), "reverse mode vs finite differences")


# --------------------------------------------------------------------------------------------------
# Regime switches and degenerate data: finite, and one of the one-sided derivatives


def one_sided(f, X, h):
    """Forward and backward one-sided differences at every row of X: (case, output, parameter)."""
    T = np.asarray(X, float)
    N, P = T.shape
    E = np.eye(P)[None] * steps_for(T, h)[:, None, :]
    rows = np.concatenate([T[:, None], T[:, None] + E, T[:, None] - E], axis=1).reshape(-1, P)
    J, values, _ = forward(f, rows)
    V = values.reshape(N, 2 * P + 1, -1)
    right = (V[:, 1 : P + 1] - V[:, :1]) / steps_for(T, h)[:, :, None]
    left = (V[:, :1] - V[:, P + 1 :]) / steps_for(T, h)[:, :, None]
    J = J.reshape(N, 2 * P + 1, -1, P)[:, 0]
    return J, right.transpose(0, 2, 1), left.transpose(0, 2, 1), V[:, 0]


def assert_one_sided(J, right, left, names, rtol=1e-5):
    """Each partial derivative equals the right or the left one-sided difference."""
    scale = np.maximum(np.abs(right), np.abs(left)) + 1e-3 * np.max(np.abs(right))
    ok = (np.abs(J - right) <= rtol * scale) | (np.abs(J - left) <= rtol * scale)
    bad = np.argwhere(~ok)
    assert ok.all(), [
        (int(c), names[o], int(p), J[c, o, p], right[c, o, p], left[c, o, p]) for c, o, p in bad[:5]
    ]


def stick_at_end_cases():
    """Planar contacts where the collision ends exactly where slip stops (Poisson: I2 = p_stick)."""
    cases = []
    rng = np.random.default_rng(7)
    for _ in range(1000):
        if len(cases) == 4:
            break
        K, c, cnn = 3.0 + rng.uniform(0, 1), rng.uniform(-0.5, 0.5), 1.0 + rng.uniform(0, 0.5)
        mu = 0.6
        vt, vn = rng.uniform(1.2, 3.0), -1.0
        rate = -mu * K + c  # slip along +t: d V_t / dp
        stop = vt / -rate
        b_n = cnn - mu * c  # d V_n / dp in slip
        p1 = -vn / b_n
        kappa = stop / p1 - 1.0  # Poisson's end at the stop
        if 0.1 < kappa < 0.9 and abs(c / K) < mu:
            cases.append(pack(mu, kappa, [vt, vn], [[K, c], [c, cnn]]))
    assert len(cases) == 4
    return np.array(cases)


def stick_at_compression_end_cases():
    """Planar contacts whose slip stops exactly at the end of compression (trap 10): there
    V_n = V_tau = 0, so I1 = I0 = p_stick."""
    cases = []
    for K, c, cnn, mu in (
        (3.5, 0.2, 1.0, 0.5),
        (2.0, -0.3, 1.5, 0.8),
        (2.5, 0.1, 1.2, 0.3),
        (3.0, -0.5, 2.0, 1.0),
        (1.5, 0.4, 0.8, 0.9),
        (4.0, 0.0, 1.0, 0.2),
    ):
        b_n = cnn - mu * c
        vt = (mu * K - c) / b_n  # |d V_t / dp| times p1 = -V_n- / b_n, with V_n- = -1
        cases.append(pack(mu, 0.7, [vt, -1.0], [[K, c], [c, cnn]]))
    return np.array(cases)


def check_switch_is_one_sided(f, X, coincide):
    """At a regime switch (the rows `X`): the fields named in each pair of `coincide` are equal, the
    two one-sided derivatives differ (the switch is real), and forward mode gives one of them for
    every field; reverse mode is as finite and equals forward mode."""
    names = output_names(2)
    J, right, left, values = one_sided(f, X, 1e-7)
    assert np.all(np.isfinite(J))
    out = dict(zip(names, values.T))
    for a, b in coincide:
        np.testing.assert_allclose(out[a], out[b], rtol=1e-12)
    assert np.max(np.abs(right - left)) > 1e-2
    assert_one_sided(J, right, left, names)
    J_rev = reverse(f, X)
    assert np.all(np.isfinite(J_rev))
    np.testing.assert_allclose(J_rev, J, rtol=1e-9, atol=1e-12)


def test_gradients_at_stick_exactly_at_the_end_are_one_sided():
    check_switch_is_one_sided(contact_fn(Poisson, 2), stick_at_end_cases(), [("p_stick", "p_end")])


def test_gradients_at_stick_exactly_at_the_end_of_compression():
    # Trap 10: slip stops exactly at I1, so I0 = I1 = p_stick in exact arithmetic. Every field,
    # p_min_energy included, has one of the one-sided gradients (p_min_energy used to keep d p_stick
    # but drop d Z(p_stick) when rounding put I0 at offset 0 of the stick phase: -0.605 against the
    # one-sided 0 and -0.335 for d/dmu)
    check_switch_is_one_sided(
        contact_fn(Newton, 2),
        stick_at_compression_end_cases(),
        [("p_stick", "p_compression"), ("p_min_energy", "p_compression")],
    )


def test_gradients_never_nan_planar():
    """V_tau- = 0, mu = 0 (as data), a coefficient of 0, grazing impacts (V_n- = -1e-9),
    normal incidence on a coupled contact: finite values and gradients, every rule."""
    C = [[3.0, 0.4], [0.4, 1.2]]
    rows = [
        pack(0.5, 0.6, [0.0, -1.0], C),  # no initial slip, stick possible
        pack(0.1, 0.6, [0.0, -1.0], C),  # no initial slip, stick impossible: slip starts
        pack(0.0, 0.6, [0.7, -1.0], C),  # mu = 0 as data
        pack(0.0, 0.6, [0.0, -1.0], C),  # mu = 0 and no slip
        pack(0.5, 0.0, [0.7, -1.0], C),  # coefficient 0: ends at the anchor (trap 8)
        pack(0.5, 0.6, [0.7, -1e-9], C),  # grazing
        pack(0.05, 0.6, [1.0, -1e-9], C),  # grazing, slip throughout
        pack(2.0, 0.6, [1e-12, -1.0], C),  # almost no slip
    ]
    for rule_cls in RULES:
        f = contact_fn(rule_cls, 2)
        J, values, fl = forward(f, np.array(rows))
        assert np.all(fl[:, 4] == 1), rule_cls
        assert np.all(np.isfinite(values)), rule_cls
        assert np.all(np.isfinite(J)), rule_cls
        J_rev = reverse(f, np.array(rows))
        assert np.all(np.isfinite(J_rev)), rule_cls
        np.testing.assert_allclose(J_rev, J, rtol=1e-6, atol=1e-6 * np.max(np.abs(J)))


def test_mu_zero_gradient_is_the_right_derivative():
    # mu >= 0: at mu = 0 the derivative is the one-sided one from the right.
    C = [[3.0, 0.4], [0.4, 1.2]]
    X = np.array([pack(0.0, 0.6, [0.7, -1.0], C)])
    for rule_cls in (Newton, Ivanov):
        f = contact_fn(rule_cls, 2)
        J, right, _, _ = one_sided(f, X, 1e-7)
        scale = np.max(np.abs(right[:, :, 0])) + 1e-12
        np.testing.assert_allclose(J[:, :, 0], right[:, :, 0], atol=1e-5 * scale)


# --------------------------------------------------------------------------------------------------
# The integrated 3-D path (diffrax with events): 4 rules x 8 cases


def random_3d_cases(rng, rule_cls, n):
    cases = []
    for i in range(n):
        if i % 3 == 0:  # near RESUME: turning slip that stops, then resumes
            # RESUME stops with stick impossible, which is not generic in 3-D
            C0, v0, mu0 = RESUME
            A = rng.normal(size=(3, 3)) * 0.03
            C = C0 + 0.5 * (A + A.T)
            v = v0 * (1 + rng.uniform(-0.05, 0.05, size=3))
            mu = mu0 * (1 + rng.uniform(-0.05, 0.05))
        else:
            C = random_spd(rng, 3)
            v = random_approach(rng, 3)
            mu = rng.uniform(0.03, 0.15) if i % 3 == 1 else rng.uniform(0.2, 1.5)
        cases.append(pack(mu, random_coefficient(rng, rule_cls), v, C))
    return np.array(cases)


def ode_margins_ok(theta, values, fl, names, margin):
    out = dict(zip(names, values))
    if not (fl[3] == 1 and fl[4] == 1):
        return False
    mu, _, v, C = unpack(jnp.asarray(theta), 3)
    C = np.asarray(C)
    r = np.linalg.norm(np.linalg.solve(C[:2, :2], C[:2, 2]))
    if abs(r - float(mu)) < margin * float(mu):
        return False
    p2, ps = out["p_end"], out["p_stick"]
    if fl[2]:  # slip stopped before the end
        for p in (out["p_compression"], out["p_min_energy"], p2):
            if abs(ps - p) < margin * p2:
                return False
    return True


def ode_fn(rule_cls):
    """The integrated path's function, with the default adjoint (forward mode through the
    integration in both modes, `_gather`)."""
    return contact_fn(rule_cls, 3, **ODE_OPTIONS)


def ode_cases():
    """For each rule, 8 random 3-D contacts with turning slip away from regime switches (screened
    from `ROWS_3D` candidates), the forward-mode Jacobians and central differences (h = 1e-4), and
    the forward-mode Jacobians at `never_nan_rows_3d`. Every rule in one batch (the rule's kind as
    data): the candidates in one call, the stencils in another, of the same program."""
    h = 1e-4
    names = output_names(3)
    f = ode_fn(None)
    cands = [
        random_3d_cases(np.random.default_rng(300 + i), rule_cls, ROWS_3D)
        for i, rule_cls in enumerate(RULES)
    ]
    kinds = np.repeat([RULE_KINDS[r.name] for r in RULES], ROWS_3D)
    allc = np.concatenate(cands)
    _, values, fl = forward(f, allc, kinds)
    chosen = []
    for i in range(len(RULES)):
        rows = range(i * ROWS_3D, (i + 1) * ROWS_3D)
        keep = [j for j in rows if ode_margins_ok(allc[j], values[j], fl[j], names, 1e-2)]
        keep = stratified(keep, fl[:, :3], 8)
        chosen.append(allc[keep])
    P = chosen[0].shape[1]
    points = np.concatenate([stencil(T, h) for T in chosen])
    per_rule = len(points) // len(RULES)
    nan_rows = never_nan_rows_3d()  # in the same call
    kinds = np.repeat(kinds[::ROWS_3D], per_rule)
    kinds = np.concatenate([kinds, np.full(len(nan_rows), RULE_KINDS["ivanov"])])
    J, values, fl = forward(f, np.concatenate([points, nan_rows]), kinds)
    out = {"never_nan": (J[len(points) :], values[len(points) :], fl[len(points) :])}
    for i, (rule_cls, T) in enumerate(zip(RULES, chosen)):
        sl = slice(i * per_rule, (i + 1) * per_rule)
        fl_r = fl[sl].reshape(len(T), 2 * P + 1, -1)
        assert np.all(fl_r == fl_r[:, :1]), "a stencil crosses a regime switch"
        J_r = J[sl].reshape(len(T), 2 * P + 1, -1, P)[:, 0]
        out[rule_cls] = (T, J_r, central_differences(values[sl], T, h), fl_r[:, 0])
    return out


def never_nan_rows_3d():
    """3-D: V_tau- = 0, mu = 0 as data, grazing turning slip, a slip direction that cannot turn
    (closed form inside the integrating path's graph); Ivanov's rule."""
    C = np.array([[2.0, 0.3, 0.2], [0.3, 1.5, 0.1], [0.2, 0.1, 1.0]])
    return np.array(
        [
            pack(0.5, 0.6, [0.0, 0.0, -1.0], C),
            pack(0.05, 0.6, [0.0, 0.0, -1.0], C),
            pack(0.0, 0.6, [0.5, 0.3, -1.0], C),
            pack(0.5, 0.6, [0.5, 0.3, -1e-9], C),
            pack(0.3, 0.6, [0.5, 0.0, -1.0], np.diag([2.0, 2.0, 1.0])),
        ]
    )


def test_ode_path_gradients():
    """The integrated path's derivatives, every rule, with the default adjoint: forward mode
    (`ode_cases`) and reverse mode (the transpose of the slip phase's forward-mode Jacobian, with
    the events' implicit derivatives) against central differences and each other; the cases cover
    every 3-D path; the rows of `never_nan_rows_3d` have finite values and gradients in both modes.
    One test, so that the two programs (forward and reverse mode of every rule, the costliest of
    the suite) are compiled in one worker process only. Diffrax's own adjoints, given explicitly:
    test_slip_ode (slow suite)."""
    cases = ode_cases()
    names = output_names(3)
    for rule_cls in RULES:
        T, J_fwd, J_fd, regime = cases[rule_cls]
        assert np.all(regime[:, 3] == 1), f"{rule_cls.name}: every case integrates turning slip"
        assert np.all(np.isfinite(J_fwd)), rule_cls.name
        e = relative_error(J_fwd, J_fd)
        assert np.max(e) <= 1e-4, report(
            e, names, f"{rule_cls.name}: forward mode vs finite differences"
        )
    regime = np.concatenate([cases[r][3] for r in RULES])
    stuck, reversed_, stopped = regime[:, 0] == 1, regime[:, 1] == 1, regime[:, 2] == 1
    assert np.sum(~stopped) >= 3, "turning slip throughout"
    assert np.sum(stuck) >= 3, "turning slip, then stick"
    assert np.sum(reversed_) >= 2, "turning slip, then resumed slip (3.6)"

    J, values, fl = cases["never_nan"]
    assert np.all(fl[:, 4] == 1)
    assert np.all(np.isfinite(values)) and np.all(np.isfinite(J))
    assert fl[3, 3] == 1, "the grazing case integrates"
    assert not np.any(fl[[0, 1, 2, 4], 3]), "the others take the closed form"

    # reverse mode: every rule's cases and the never-NaN rows in one call
    nan_rows = never_nan_rows_3d()
    T = np.concatenate([cases[r][0] for r in RULES] + [nan_rows])
    kinds = np.repeat([RULE_KINDS[r.name] for r in RULES], [len(cases[r][0]) for r in RULES])
    kinds = np.concatenate([kinds, np.full(len(nan_rows), RULE_KINDS["ivanov"])])
    J_all = reverse(ode_fn(None), T, kinds)
    assert np.all(np.isfinite(J_all[len(T) - len(nan_rows) :]))
    start = 0
    for rule_cls in RULES:
        _, J_fwd, J_fd, _ = cases[rule_cls]
        J_rev = J_all[start : start + len(J_fwd)]
        start += len(J_fwd)
        e = relative_error(J_rev, J_fd)
        assert np.max(e) <= 1e-4, report(
            e, names, f"{rule_cls.name}: reverse mode vs finite differences"
        )
        e2 = relative_error(J_rev, J_fwd)
        assert np.max(e2) <= 1e-7, report(e2, names, f"{rule_cls.name}: reverse vs forward mode")


# --------------------------------------------------------------------------------------------------
# Sphere observables: 4 rules x 25 cases
#
# theta = (mu, coefficient, angle, speed, spin, radius, inertia factor J / (m R^2)): the approach
# (v_minus) and the body (C = diag(1/m + R^2/J, 1/m)). The outputs are the five observables and ten
# fields of the sphere's contact solution: 7 parameters and 15 outputs like the planar contact
# above, so the batched derivatives of the planar solve are compiled once for both.

OBS = (
    "normal_cor",
    "tangential_cor",
    "loss_coefficient",
    "rebound_spin_rad_s",
    "rebound_angle_deg",
)
SPHERE_OUTPUTS = OBS + (
    "impulse_t",
    "impulse_n",
    "v_plus_t",
    "v_plus_n",
    "energy_change",
    "normal_work",
    "p_compression",
    "p_min_energy",
    "p_end",
    "coefficient_ivanov",
)


def observables_fn(rule_cls, mass):
    def f(theta):
        mu, k, angle, speed, spin, radius, factor = theta
        o = sphere_rebound(
            angle,
            speed,
            mu=mu,
            rule=rule_cls(k),
            radius=radius,
            mass=mass,
            inertia=factor * mass * radius * radius,
            spin=spin,
            throw=False,
        )
        sol = o.solution
        out = jnp.concatenate(
            [
                jnp.stack([o.get(q) for q in OBS]),
                sol.impulse,
                sol.v_plus,
                jnp.stack(
                    [
                        sol.energy_change,
                        sol.normal_work,
                        sol.p_compression,
                        sol.p_min_energy,
                        sol.p_end,
                        sol.coefficients.ivanov,
                    ]
                ),
            ]
        )
        return out, flags(sol)

    return f


def random_sphere_cases(rng, rule_cls, n):
    rows = []
    for _ in range(n):
        speed = rng.uniform(0.5, 10.0)
        radius = rng.uniform(1e-3, 0.05)
        rows.append(
            [
                rng.uniform(0.05, 0.8),
                random_coefficient(rng, rule_cls),
                rng.uniform(3.0, 85.0),
                speed,
                rng.uniform(-0.3, 0.3) * speed / radius,
                radius,
                rng.uniform(0.3, 0.7),
            ]
        )
    return np.array(rows)


@pytest.mark.parametrize("rule_cls", RULES, ids=lambda r: r.name)
def test_observable_gradients(rule_cls):
    rng = np.random.default_rng(500 + RULES.index(rule_cls))
    h = 1e-6
    f = observables_fn(rule_cls, mass=0.05)
    cands = random_sphere_cases(rng, rule_cls, 32)
    J, values, fl = forward(f, stencil(cands, h))
    P = cands.shape[1]
    N = len(cands)
    values3 = values.reshape(N, 2 * P + 1, -1)
    fl3 = fl.reshape(N, 2 * P + 1, -1)
    # away from the slip/stick switch: the regime is the same at every stencil point
    keep = [i for i in range(N) if np.all(fl3[i] == fl3[i, 0]) and np.all(fl3[i, :, 4] == 1)][:25]
    assert len(keep) == 25
    regime = fl3[keep, 0]
    assert np.sum(regime[:, 0] == 1) >= 3 and np.sum(regime[:, 2] == 0) >= 3
    T = cands[keep]
    J_fwd = J.reshape(N, 2 * P + 1, -1, P)[keep, 0]
    J_fd = central_differences(values3[keep].reshape(-1, values.shape[-1]), T, h)
    J_rev = reverse(f, T)
    assert_gradients(J_fwd, J_rev, J_fd, SPHERE_OUTPUTS, rtol=1e-6)


def test_observable_gradients_never_nan():
    """Normal incidence with and without spin, mu = 0, a coefficient of 0, grazing, and backspin
    that brings the contact point to rest (V_tau- = 0)."""
    rows = np.array(
        [
            [0.3, 0.7, 0.0, 3.0, 0.0, 0.01, 0.4],  # head-on: tangential_cor is NaN
            [0.3, 0.7, 0.0, 3.0, 50.0, 0.01, 0.4],  # head-on with spin
            [0.0, 0.7, 40.0, 3.0, 0.0, 0.01, 0.4],  # mu = 0
            [0.3, 0.0, 40.0, 3.0, 0.0, 0.01, 0.4],  # coefficient 0
            [0.3, 0.7, 89.99, 3.0, 0.0, 0.01, 0.4],  # grazing
            [0.3, 0.7, 30.0, 3.0, 150.0, 0.01, 0.4],  # contact point at rest tangentially
        ]
    )
    for rule_cls in RULES:
        f = observables_fn(rule_cls, mass=0.05)
        J, values, fl = forward(f, rows)
        assert np.all(fl[:, 4] == 1)
        finite = np.isfinite(values)
        assert not finite[0, 1] and not finite[1, 1], "tangential_cor is undefined head-on"
        finite[0:2, 1] = True
        assert finite.all(), (rule_cls, values)
        assert np.all(np.isfinite(J)), rule_cls
        J_rev = reverse(f, rows)
        assert np.all(np.isfinite(J_rev)), rule_cls
