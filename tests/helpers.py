"""Shared helpers of the test suite: the contacts several test files use (the paper's rod, the
90-degree turn into stick, 3-D slip resumption), the four rules, random contacts, dtype-scaled
tolerances, one batched solve whose compiled programs the test files share, and an independent
high-accuracy reference solver (numpy + scipy, integrating in p = I_n directly, not in the
regularised variable the library uses)."""

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

import jaximpact as ji

# The four restitution rules, in the order of their kinds (`jaximpact.RULE_KINDS`).
RULE_CLASSES = (ji.Newton, ji.Poisson, ji.Stronge, ji.Ivanov)
RULES = {cls.name: cls for cls in RULE_CLASSES}
KIND = dict(ji.RULE_KINDS)

# The paper's rod (section 3.2; docs/PAPER_NOTES.md, exact values): C and V- in (tau, n) at the
# contact of a rod (L = m = 1, J = 1/6) at 45 degrees to the plane, with mu = 1.
# (JAX arrays: the suite runs in float64, conftest.py.)
ROD_C = jnp.array([[4.0, -3.0], [-3.0, 4.0]])
ROD_V = jnp.array([0.6, -1.0])
# A solid sphere of unit mass and radius on a plane: k_t = 1/m + R^2/J = 7/2.
SPHERE_C = jnp.diag(jnp.array([3.5, 1.0]))

# 3-D contacts `(C, V-, mu)`: turning slip that sticks after turning by 92 degrees (with Newton's
# e = 0.6), and turning slip that stops where stick is impossible and resumes along theta0 (3.6)
# (with Ivanov's eta = 0.5): stopping with stick impossible is not generic in 3-D.
TURN_90 = (
    np.array(
        [
            [1.2487291611631393, 0.034263070910657015, 0.07225348370068749],
            [0.034263070910657015, 1.7644143782774568, -0.1604705400909782],
            [0.07225348370068749, -0.1604705400909782, 1.7932033278818253],
        ]
    ),
    np.array([-0.09284265183486211, 0.5789130905372006, -0.8304316756031935]),
    1.011122281149359,
)
RESUME = (
    np.array(
        [
            [1.366412345341455, -1.1121727887710569, 0.7080963754178039],
            [-1.1121727887710569, 2.133483100840789, 0.4238098325746632],
            [0.7080963754178039, 0.4238098325746632, 2.601571132828549],
        ]
    ),
    np.array([-0.3242863515539307, -0.06750132891287158, -0.7414503228988529]),
    1.1266569943599634,
)


def tol(dtype, factor=1.0):
    """A tolerance scaled to the dtype's resolution: about 1e-12 (float64) or 1e-4 (float32)."""
    eps = np.finfo(np.dtype(dtype)).eps
    return factor * (1e4 * eps if eps < 1e-10 else 1e3 * eps)


def random_spd(rng, dim=3, cond=None):
    """A random symmetric positive-definite matrix, optionally with a given condition number."""
    A = rng.normal(size=(dim, dim))
    Q, _ = np.linalg.qr(A)
    if cond is None:
        eig = rng.uniform(0.2, 3.0, size=dim)
    else:
        eig = np.geomspace(1.0, cond, dim)
        rng.shuffle(eig)
    C = Q @ np.diag(eig) @ Q.T
    return 0.5 * (C + C.T)


def random_approach(rng, dim=3, min_normal=0.1):
    """A random approaching relative velocity (V_n < 0)."""
    v = rng.normal(size=dim)
    v[-1] = -abs(v[-1]) - min_normal
    return v


def random_turning_cases(n, seed):
    """`n` random 3-D contacts `(C, V-, mu, rule name, coefficient)`, the rules in turn (Ivanov's
    eta in [-0.9, 0.95], the others' coefficients in [0.05, 0.95], mu in [0.1, 1.5])."""
    rng = np.random.default_rng(seed)
    out = []
    names = list(RULES)
    for i in range(n):
        C = random_spd(rng)
        v = random_approach(rng)
        mu = float(rng.uniform(0.1, 1.5))
        name = names[i % 4]
        coef = (
            float(rng.uniform(0.05, 0.95)) if name != "ivanov" else float(rng.uniform(-0.9, 0.95))
        )
        out.append((C, v, mu, name, coef))
    return out


def turning_cases(n, seed):
    """`random_turning_cases(n, seed)`, then TURN_90 with Newton's e = 0.6 and RESUME with
    Ivanov's eta = 0.5."""
    return random_turning_cases(n, seed) + [(*TURN_90, "newton", 0.6), (*RESUME, "ivanov", 0.5)]


# --------------------------------------------------------------------------------------------------
# One batched solve for the test files


BATCH = 64  # every batch of `solve_cases` is padded to a multiple of this


@functools.cache
def _batched_solve(options):
    def one(C, v, mu, kind, k):
        return ji.solve(C, v, mu=mu, rule=ji.RuleSpec(kind, k), throw=False, **dict(options))

    return jax.jit(jax.vmap(one))


def case_columns(cases):
    """The contacts `cases` (tuples `(C, V-, mu, rule name, coefficient)`) as numpy columns `(C, V-,
    mu, kind, coefficient)`, the rows padded (repeated) to a multiple of `BATCH`, and the number of
    real rows."""
    n = len(cases)
    idx = np.arange(-(-n // BATCH) * BATCH) % n
    columns = (
        np.stack([np.asarray(c[0]) for c in cases]),
        np.stack([np.asarray(c[1]) for c in cases]),
        np.array([c[2] for c in cases]),
        np.array([KIND[c[3]] for c in cases], np.int32),
        np.array([c[4] for c in cases]),
    )
    return [x[idx] for x in columns], n


def solve_cases(cases, dtype=jnp.float64, **options):
    """The contacts `cases` (as for `case_columns`) solved as one vmapped batch in `dtype`, as numpy
    arrays. The rules are data (`RuleSpec`) and the rows are padded to a multiple of `BATCH`, so
    that every test file that solves contacts of one dimension with the same options shares one
    compiled program. `options` go to `solve`; the stiff solver is left out unless given
    (`stiff_solver=None`: traced data would build it beside the explicit one, and the contacts of
    these tests are well conditioned)."""
    columns, n = case_columns(cases)
    args = [jnp.asarray(x, jnp.int32 if i == 3 else dtype) for i, x in enumerate(columns)]
    sol = _batched_solve(tuple(sorted(({"stiff_solver": None} | options).items())))(*args)
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], sol)


# --------------------------------------------------------------------------------------------------
# Independent reference


@dataclasses.dataclass
class Reference:
    p1: float
    p0: float
    p_end: float
    p_stick: float
    impulse: np.ndarray
    v_plus: np.ndarray
    energy_change: float
    normal_work: float


def _theta0(K, c, mu):
    def f(lam):
        x = np.linalg.solve(lam * np.eye(len(c)) + mu * K, c)
        return np.linalg.norm(x) - 1.0

    hi = 1.0
    while f(hi) > 0:
        hi *= 2.0
    lam = brentq(f, 0.0, hi, xtol=1e-15, rtol=1e-15)
    x = np.linalg.solve(lam * np.eye(len(c)) + mu * K, c)
    return x / np.linalg.norm(x)


class ReferenceTooSlow(Exception):
    """`reference_solve` ran past its `time_limit_s`."""


def reference_solve(C, v, mu, rule_name, coef, rtol=1e-13, stick_tol=1e-12, time_limit_s=None):
    """Solve one contact independently of the library: scipy DOP853 in p = I_n with the slip direction
    theta = V_tau / |V_tau| (1.3), stop at |V_tau| = stick_tol |V-|, then the exact linear phase after
    it; milestones by brentq on the dense output.

    Near the stick boundary (`|K^-1 c|` close to `mu`) the slip phase is stiff in `p` and the explicit
    integration can take minutes; `time_limit_s` then raises `ReferenceTooSlow`."""
    deadline = None if time_limit_s is None else time.monotonic() + time_limit_s
    C = np.asarray(C, float)
    v = np.asarray(v, float)
    dim = len(v)
    scale = np.linalg.norm(v)
    K, c = C[:-1, :-1], C[:-1, -1]

    def V_of(It, p):
        return v + C @ np.concatenate([It, [p]])

    def rhs(p, y):
        if deadline is not None and time.monotonic() > deadline:
            raise ReferenceTooSlow(f"reference_solve: over {time_limit_s} s")
        V = V_of(y[: dim - 1], p)
        vt = V[:-1]
        w = np.linalg.norm(vt)
        th = vt / w
        return np.concatenate([-mu * th, [V[-1], V[-1] - mu * w]])

    def ev(p, y):
        V = V_of(y[: dim - 1], p)
        return np.linalg.norm(V[:-1]) - stick_tol * scale

    ev.terminal = True
    ev.direction = -1
    y0 = np.zeros(dim + 1)
    pmax = 50.0 * scale / np.min(np.linalg.eigvalsh(C))
    if np.linalg.norm(v[:-1]) > stick_tol * scale and mu > 0:
        sol = solve_ivp(
            rhs,
            (0.0, pmax),
            y0,
            method="DOP853",
            rtol=rtol,
            atol=rtol * 1e-3 * scale,
            events=ev,
            dense_output=True,
        )
        stuck = sol.status == 1
        ps = sol.t[-1]
        ys = sol.y[:, -1]
        dense = sol.sol
    else:
        stuck, ps, ys, dense = True, 0.0, y0, None
    if stuck:
        kinv_c = np.linalg.solve(K, c)
        if np.linalg.norm(kinv_c) <= mu:
            d = np.concatenate([-kinv_c, [1.0]])
        else:
            d = np.concatenate([-mu * _theta0(K, c, mu), [1.0]])
        Is = np.concatenate([ys[: dim - 1], [ps]])
        Vs = v + C @ Is
        b = C @ d
        phi = d @ b
        Zs = Vs[-1]
    else:
        ps = np.inf

    def state(p):
        """(I, V, W, E, Z) at p."""
        if p <= ps and dense is not None:
            y = dense(p) if p > 0 else y0
            I = np.concatenate([y[: dim - 1], [p]])
            V = v + C @ I
            Z = V[-1] - mu * np.linalg.norm(V[:-1])
            return I, V, y[dim - 1], y[dim], Z
        x = p - ps
        I = Is + d * x
        V = Vs + b * x
        W = ys[dim - 1] + Vs[-1] * x + 0.5 * b[-1] * x * x
        E = ys[dim] + Zs * x + 0.5 * phi * x * x
        return I, V, W, E, Zs + phi * x

    def first_up_root(f, lo=0.0):
        grid_hi = ps if np.isfinite(ps) else pmax
        grid = np.linspace(lo, grid_hi, 4001) if grid_hi > lo else np.array([lo])
        vals = [f(p) for p in grid]
        for a, b_, fa, fb in zip(grid[:-1], grid[1:], vals[:-1], vals[1:]):
            if fa <= 0 < fb or (fa < 0 <= fb):
                if fb == 0:
                    return b_
                return brentq(f, a, b_, xtol=1e-15, rtol=1e-15)
        # in the linear tail: scan outward
        a = max(grid[-1], lo)
        step = max(grid_hi, 1e-3 * scale / np.max(np.linalg.eigvalsh(C)))
        b_ = a + step
        while f(b_) <= 0:
            a, b_ = b_, b_ + 2 * (b_ - a)
        if f(a) > 0:
            return a
        return brentq(f, a, b_, xtol=1e-15, rtol=1e-15)

    p1 = first_up_root(lambda p: state(p)[1][-1])
    p0 = first_up_root(lambda p: state(p)[4], lo=p1)
    W1 = state(p1)[2]
    E0 = state(p0)[3]
    if rule_name == "newton":
        level = -coef * v[-1]
        p2 = p1 if coef == 0 else first_up_root(lambda p: state(p)[1][-1] - level, lo=p1)
    elif rule_name == "poisson":
        p2 = (1 + coef) * p1
    elif rule_name == "stronge":
        target = (1 - coef**2) * W1
        p2 = p1 if coef == 0 else first_up_root(lambda p: state(p)[2] - target, lo=p1)
    elif rule_name == "ivanov":
        target = (1 - coef**2) * E0
        if coef >= 0:
            p2 = p0 if coef == 0 else first_up_root(lambda p: state(p)[3] - target, lo=p0)
        else:
            p2 = first_up_root(lambda p: target - state(p)[3], lo=0.0)
    else:
        raise ValueError(rule_name)
    I, V, W, E, _ = state(p2)
    dT = 0.5 * (v + V) @ I
    return Reference(p1, p0, p2, ps if ps <= p2 else np.nan, I, V, dT, W)
