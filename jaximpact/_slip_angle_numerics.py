"""The numerics of the slip-angle solve (`_slip_angle`): Chebyshev-Lobatto panels and their
interpolation, sine and cosine as polynomials after an argument reduction with their exact derivative,
the slip flow's rays (the zeros of `h`, deflated), the logistic arc variable's singular factors, and the
well-conditioned elementary functions the ray tail needs. Each is a pure function of arrays; the solve
itself, its milestones and its batch entry are in `_slip_angle`.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._custom_types import Scalar
from ._safe_math import safe_div, safe_norm, safe_sqrt


def _chebyshev(n: int):
    cheb = np.polynomial.chebyshev
    t = -np.cos(np.pi * np.arange(n) / (n - 1))
    vinv = np.linalg.inv(cheb.chebvander(t, n - 1))
    # S[i, j]: the weight of f(t_j) in int_{-1}^{t_i} f (the interpolant integrated exactly)
    S = np.stack([cheb.chebval(t, cheb.chebint(vinv[:, j], lbnd=-1)) for j in range(n)], axis=1)
    w = (-1.0) ** np.arange(n)
    w[0] *= 0.5
    w[-1] *= 0.5
    return t, S, w


_CHEB: dict = {}
_ROOT_ITERS = 6
_LOG2 = float(np.log(2.0))  # a Python float: weakly typed, so float32 stays float32


def _cheb(n: int, dtype):
    key = (n, jnp.dtype(dtype).name)
    if key not in _CHEB:
        t, S, w = _chebyshev(n)
        _CHEB[key] = (t.astype(dtype), S.astype(dtype), w.astype(dtype))
    return tuple(jnp.asarray(x) for x in _CHEB[key])


def _interp(vals: Float[Array, "n k"], t: Scalar, nodes, weights) -> Float[Array, " k"]:
    """The panel's interpolant at `t` in `[-1, 1]` (barycentric formula for Lobatto nodes)."""
    d = t - nodes
    exact = d == 0
    q = weights / jnp.where(exact, 1.0, d)
    q = jnp.where(jnp.any(exact), exact.astype(vals.dtype), q)
    # a sum, not a product: under vmap a contraction is a kernel of its own in every iteration
    return jnp.sum(q[:, None] * vals, axis=0) / jnp.sum(q)


# --------------------------------------------------------------------------------------------------
# Sines and cosines as polynomials
#
# XLA on the CPU computes `sin` and `cos` element by element through a scalar routine: measured 23 ns
# per element in float64 and 12 ns in float32, against 2 ns for `exp` and under 1 ns for a polynomial
# that vectorizes (measured on 2e6 elements); `_sincos` gives the pair in 10 ns (float64) and 2 to 4 ns
# (float32). `_sincos` reduces the angle to
# `|r| <= pi / 4` (Cody and Waite: `pi / 2` split into a head of 8 bits, so that `n * head` is exact,
# and a tail) and evaluates the Taylor polynomials of degree 17 and 18, whose truncation error is
# below `(pi / 4)^19 / 19! = 8e-20`: as accurate as the library routines for the angles of a
# contact (`|x|` below `1e4`), in float32 and float64.

_PIO2_HEAD = 1.5703125  # 201 / 128
_PIO2_TAIL = 4.8382679489661923132e-4  # pi / 2 - head, to 20 digits (np.pi / 2 is rounded)
_SIN_COEFFS = tuple((-1.0) ** k / math.factorial(2 * k + 1) for k in range(9))
_COS_COEFFS = tuple((-1.0) ** k / math.factorial(2 * k) for k in range(10))


def _horner(coeffs, x):
    acc = coeffs[-1] * jnp.ones_like(x)
    for c in coeffs[-2::-1]:
        acc = acc * x + c
    return acc


@jax.custom_jvp
def _sincos(x):
    """`(sin x, cos x)` by argument reduction and polynomials (above): vectorizes. Its derivative is
    the exact one, `(cos x, -sin x) dx` from the values themselves (`_sincos_jvp`): differentiating
    the polynomials instead doubled the work of forward mode (measured: the forward-mode gradient of
    the slip-angle solve went from 1.8x to 4.3x the forward)."""
    n = jnp.floor(x * (2.0 / np.pi) + 0.5)
    r = (x - n * _PIO2_HEAD) - n * _PIO2_TAIL
    r2 = r * r
    s = r * _horner(_SIN_COEFFS, r2)
    c = _horner(_COS_COEFFS, r2)
    q = n - 4.0 * jnp.floor(0.25 * n)  # n mod 4, in {0, 1, 2, 3}
    swap = (q == 1.0) | (q == 3.0)
    sin = jnp.where(swap, c, s)
    cos = jnp.where(swap, s, c)
    sin = jnp.where(q >= 2.0, -sin, sin)
    cos = jnp.where((q == 1.0) | (q == 2.0), -cos, cos)
    return sin, cos


@_sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    sin, cos = _sincos(x)
    return (sin, cos), (cos * dx, -sin * dx)


# --------------------------------------------------------------------------------------------------
# The angle flow


def _ghk(phi, A, b, mu):
    """`g`, `h` and `dh/dphi` at the angle `phi` (module docstring)."""
    s, c = _sincos(phi)
    return _ghk_cs(c, s, A, b, mu)


def _ghk_cs(c, s, A, b, mu):
    """`_ghk` from `cos phi`, `sin phi`."""
    c2 = c * c - s * s
    s2 = 2.0 * s * c
    half_diff = 0.5 * (A[1, 1] - A[0, 0])
    g = b[0] * c + b[1] * s - mu * (0.5 * (A[0, 0] + A[1, 1]) - half_diff * c2 + A[0, 1] * s2)
    h = b[1] * c - b[0] * s - mu * (half_diff * s2 + A[0, 1] * c2)
    dh = -b[1] * s - b[0] * c - mu * (2.0 * half_diff * c2 - 2.0 * A[0, 1] * s2)
    return g, h, dh


def _ray_offset(phi0, sigma, dirn, A, b, mu, grid: int):
    """The offset `t > 0` to the first zero of `h` from `phi0` in the direction `dirn` (`sigma`: the
    direction of the slip, ahead; `-sigma`: behind), the zero at `phi0 + dirn t`. Bracketed on `grid`
    angles, bisected, polished by Newton's method; the last Newton step is taken from a stopped
    iterate so that the derivative is the implicit-function one."""

    def f(t, A, b, mu, phi0):
        _, h, dh = _ghk(phi0 + dirn * t, A, b, mu)
        return sigma * h, sigma * dirn * dh

    As, bs, mus, phis = jax.lax.stop_gradient((A, b, mu, phi0))
    step = 2.0 * np.pi / grid
    ts = step * jnp.arange(1, grid + 1, dtype=phi0.dtype)
    vals, _ = f(ts, As, bs, mus, phis)
    k = jnp.argmax(
        vals <= 0
    )  # vals[-1] is at phi0 + 2 pi: sigma h > 0 there, so some zero is found
    hi = ts[k]
    lo = hi - step

    def bisect(_, lohi):
        lo, hi = lohi
        mid = 0.5 * (lo + hi)
        pos = f(mid, As, bs, mus, phis)[0] > 0
        return jnp.where(pos, mid, lo), jnp.where(pos, hi, mid)

    lo, hi = jax.lax.fori_loop(0, 12, bisect, (lo, hi))

    def newton(_, t):
        v, dv = f(t, As, bs, mus, phis)
        tn = t - safe_div(v, dv, dv != 0, 0.0)
        return jnp.clip(tn, lo, hi)

    t = jax.lax.fori_loop(0, 4, newton, 0.5 * (lo + hi))
    t = jax.lax.stop_gradient(t)
    v, dv = f(t, A, b, mu, phi0)
    return t - safe_div(v, jax.lax.stop_gradient(dv), dv != 0, 0.0)


def _deflated(trig, A, b, mu):
    """`h` on the arc as `H(phi) sin((phi - phi_b) / 2) sin((phi - phi_a) / 2)`: the coefficients of
    `H = H0 + H1 cos phi + H2 sin phi`, and the other two zeros of `z^2 h(z)` (complex).

    `z^2 h = a2 z^4 + a1 z^3 + conj(a1) z + conj(a2)`, `a1 = (b2 + i b1) / 2`,
    `a2 = -mu (A12 / 2 - i (A22 - A11) / 4)`. Dividing by `(z - z_a)(z - z_b)` leaves
    `Q = a2 z^2 + q1 z + q0` with `q1 = a1 + a2 (z_a + z_b)`, `q0 = conj(a2) / (z_a z_b)`, and
    `(z - z_a)(z - z_b) = -4 z e^{i psi} sin sin`, `psi = (phi_a + phi_b) / 2`, so
    `H = Re(-4 e^{i psi} Q(z) / z)`."""
    a1r, a1i = 0.5 * b[1], 0.5 * b[0]
    a2r, a2i = -0.5 * mu * A[0, 1], 0.25 * mu * (A[1, 1] - A[0, 0])
    ca, sa, cb, sb, cpsi, spsi = trig  # cos, sin of phi_a, phi_b, psi = (phi_a + phi_b) / 2
    Sr = ca + cb
    Si = sa + sb
    q1r = a1r + a2r * Sr - a2i * Si
    q1i = a1i + a2r * Si + a2i * Sr
    wr, wi = -4.0 * cpsi, -4.0 * spsi
    H0 = wr * q1r - wi * q1i
    H1 = 2.0 * (wr * a2r - wi * a2i)
    H2 = -2.0 * (wr * a2i + wi * a2r)
    # the other two zeros, for the hard-row flag and the panel placement only: in real arithmetic
    # (complex operations expand into large kernels that the compiler duplicates), as polar pairs
    a2r, a2i, q1r, q1i, cx, sx = jax.lax.stop_gradient(
        (a2r, a2i, q1r, q1i, ca * cb - sa * sb, sa * cb + ca * sb)  # cos, sin of phi_a + phi_b
    )
    chi = jnp.arctan2(sx, cx)
    q0r, q0i = a2r * cx - a2i * sx, -(a2i * cx + a2r * sx)  # conj(a2) e^{-i chi}
    # disc^2 = q1^2 - 4 a2 q0, and its principal square root
    dr = q1r * q1r - q1i * q1i - 4.0 * (a2r * q0r - a2i * q0i)
    di = 2.0 * q1r * q1i - 4.0 * (a2r * q0i + a2i * q0r)
    dm = jnp.hypot(dr, di)
    sr = jnp.sqrt(jnp.maximum(0.5 * (dm + dr), 0.0))
    si = jnp.where(di < 0, -1.0, 1.0) * jnp.sqrt(jnp.maximum(0.5 * (dm - dr), 0.0))
    # big = -q1 +- sqrt(disc), the one of larger modulus (no cancellation)
    pr, pi_ = -q1r + sr, -q1i + si
    mr, mi = -q1r - sr, -q1i - si
    plus = pr * pr + pi_ * pi_ >= mr * mr + mi * mi
    br, bi = jnp.where(plus, pr, mr), jnp.where(plus, pi_, mi)
    bm, a2m = jnp.hypot(br, bi), jnp.hypot(a2r, a2i)
    big_ok, a2_ok = bm > 0, a2m > 0
    log_bm = jnp.log(jnp.where(big_ok, bm, 1.0))
    log_a2m = jnp.log(jnp.where(a2_ok, a2m, 1.0))
    arg_b, arg_a2 = jnp.arctan2(bi, br), jnp.arctan2(a2i, a2r)
    # z3 = big / (2 a2), z4 = 2 q0 / big (|q0| = |a2|, arg q0 = -arg a2 - chi)
    z3 = (arg_b - arg_a2, log_bm - log_a2m - _LOG2, big_ok & a2_ok)
    z4 = (-arg_a2 - chi - arg_b, _LOG2 + log_a2m - log_bm, big_ok & a2_ok)
    return (H0, H1, H2), (z3, z4)


def _arc_distance(z, phi0, sigma, a_off, b_off):
    """The distance, in the complex `phi` plane, of the zero `z = e^{i phi_j}`, given as
    `(arg z, ln |z|, z finite and nonzero)`, from the arc `phi0 + sigma [-b_off, a_off]`."""
    ang, lr, finite = z
    im = jnp.abs(lr)
    centre = 0.5 * (a_off - b_off)
    half = 0.5 * (a_off + b_off)
    o = sigma * (ang - phi0) - centre
    o = jnp.mod(o + np.pi, 2.0 * np.pi) - np.pi
    re = jnp.maximum(jnp.abs(o) - half, 0.0)
    return jnp.where(finite, jnp.sqrt(re * re + im * im), jnp.inf)


def _u_singularity(z3, z4, d3, d4, phi0, sigma, a_off, b_off):
    """Where the integrands' nearest singularity off the real `u` axis lies: `(x_c, eps_u, ok)`.

    The integrands are analytic in `u` except at the images of the zeros of `H` (the zeros of `h`
    other than the two rays, `z3`, `z4` as `_arc_distance` takes them, at distances `d3`, `d4`) and
    at the logistic's poles `u = +-i pi`; near the arc, a complex pair `phi_3` lies at
    `u_c = logit(sigma (phi_3 - phi_b) / Delta)`."""
    near3 = d3 <= d4
    ang, lr, ok = (jnp.where(near3, x3, x4) for x3, x4 in zip(z3, z4))
    ang = jnp.where(ok, ang, 0.5 * np.pi)
    lr = jnp.where(ok, lr, 0.0)
    centre = 0.5 * (a_off - b_off)
    o = sigma * (ang - phi0) - centre
    o = jnp.mod(o + np.pi, 2.0 * np.pi) - np.pi
    delta = a_off + b_off
    # s_c = (o + centre + b_off + i |ln|z||) / Delta; u_c = log(s_c) - log(1 - s_c)
    s_re = (o + centre + b_off) / delta
    s_im = jnp.abs(lr) / delta
    x_c = 0.5 * (jnp.log(s_re * s_re + s_im * s_im) - jnp.log((1.0 - s_re) ** 2 + s_im * s_im))
    u_im = jnp.arctan2(s_im, s_re) - jnp.arctan2(-s_im, 1.0 - s_re)
    eps_u = jnp.maximum(jnp.abs(u_im), 1e-3)
    return x_c, eps_u, ok & (eps_u < 2.0)


def _materialise(*xs):
    """The scalars `xs`, unchanged, computed once into a buffer of their own.

    XLA on the CPU fuses a row's scalar work (the cosines of the rays, `H`) into every kernel over
    the row's nodes that reads it, and so computes it again at each node, in each such kernel
    (measured: 12 extra sines and cosines per node); an optimization barrier is dropped on the CPU.
    A product with the identity matrix is not fused, so its result is a buffer that the node
    kernels read (exact: each entry is `x * 1` plus zeros)."""
    v = jnp.stack(xs)
    v = v @ jnp.eye(len(xs), dtype=v.dtype)
    return tuple(v[i] for i in range(len(xs)))


def _materialise_nodes(*xs):
    """`_materialise` for arrays of one shape: the identity product over the stacking axis only (an
    `(k, k)` matrix, `2 k` flops per entry), so that the kernels that read the arrays read a buffer
    instead of recomputing the arrays' sines, cosines and exponentials each (measured: the node
    values of the second pass were computed three times, once per stage of quadratures)."""
    v = jnp.stack(xs)
    v = jnp.einsum("ij,j...->i...", jnp.eye(len(xs), dtype=v.dtype), v)
    return tuple(v[i] for i in range(len(xs)))


def _log1p_ratio(y):
    """`log1p(y) / y`, 1 at `y = 0`."""
    small = jnp.abs(y) < 1e-6
    ys = jnp.where(small, 1.0, y)
    return jnp.where(small, 1.0 - 0.5 * y + y * y / 3.0, jnp.log1p(ys) / ys)


def _expm1_ratio(z):
    """`expm1(z) / z`, 1 at `z = 0`."""
    small = jnp.abs(z) < 1e-6
    zs = jnp.where(small, 1.0, z)
    return jnp.where(small, 1.0 + 0.5 * z + z * z / 6.0, jnp.expm1(zs) / zs)


# --------------------------------------------------------------------------------------------------
# Milestone conditions: increasing through 0 at the milestone, on the state y = (I, W, E, V)


def _condition_q(a, q):
    """A milestone condition encoded by the 11-vector `a` (one compiled root find serves every
    milestone and rule), on `q = (V_n, |V_tau|, p, W, E)` (a sequence of five arrays of one
    shape: node arrays are read where they lie, not stacked into a copy first): linear,
    `a[:5] . q + a[5]`, or (`a[6] = 1`) energetic, `sign(p - p_a) sqrt(F - F_a) - k sqrt(-F_a)` with
    `F = W` (Stronge, anchor `I1`) or `E` (Ivanov, anchor `I0`): the square root of `F - F_a`,
    quadratic at its anchor, is linear there, so the root is simple for every coefficient."""
    # the sum written out: a product of contraction 5 is a kernel of its own under vmap
    lin = sum(q[i] * a[i] for i in range(5)) + a[5]
    F = jnp.where(a[9] > 0.5, q[4], q[3])
    sq = jnp.sign(q[2] - a[7]) * _safe_sqrt_any(jnp.maximum(F - a[8], 0.0))
    sq = sq - a[10] * safe_sqrt(-a[8])
    return jnp.where(a[6] > 0.5, sq, lin)


def _safe_sqrt_any(x):
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def _condition(a, y):
    """`_condition_q` on the state `y = (I, W, E, V)`."""
    V = y[5:8]
    return _condition_q(a, (V[2], safe_norm(V[:2]), y[2], y[3], y[4]))
