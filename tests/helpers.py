"""Shared helpers of the test suite: random contacts, dtype-scaled tolerances and an independent
high-accuracy reference solver (numpy + scipy, integrating in p = I_n directly, not in the regularised
variable the library uses)."""

import dataclasses
import time

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq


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
