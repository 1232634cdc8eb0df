"""The 3-D turning slip phase solved loop-free, by quadratures in the slip angle.

Write the slip velocity as `V_tau = r (cos phi, sin phi)`, `theta = (cos phi, sin phi)`,
`theta_perp = (-sin phi, cos phi)`, and split `C = [[A, b], [b^T, c]]` in the contact frame. With the
normal impulse `p` as the variable, the slip phase `dV/dp = C (n - mu theta)` ((1.3) with (2.3)) is

    dr/dp = g(phi),    r dphi/dp = h(phi),
    g = b.theta - mu theta^T A theta,    h = b.theta_perp - mu theta_perp^T A theta,

so the flow of the slip direction is autonomous and one-dimensional: with `phi` as the variable every
quantity is a quadrature, `ln r = int g/h dphi`, `p = int r/h dphi`, `I_tau = -mu int theta r/h dphi`,
the normal work (4.2) `W = int V_n dp`; the energy change is Kelvin's (2.5) from `I`.

- The zeros of `h` (a trigonometric polynomial of degree 2 with no constant term: 2 or 4 zeros) are the
  invariant directions (rays) of the slip; `phi` moves monotonically between two consecutive zeros and
  never crosses one. The path runs from the initial angle towards the zero ahead (`h' < 0` there: it
  attracts) and away from the zero behind. Both are bracketed on a fixed grid and polished by a fixed
  number of bisection and Newton steps.
- On that arc, `h = H(phi) sin((phi - phi_b) / 2) sin((phi - phi_a) / 2)` with `H` of degree 1 (the
  quartic `z^2 h(z)`, `z = e^{i phi}`, deflated by its two roots `e^{i phi_a}`, `e^{i phi_b}`). The
  logistic variable `u`, `phi = phi_b + sigma Delta expit(u)`, maps the arc onto the real line and
  gives `dphi / du / h` in a product form that is smooth, has no cancellation near the rays, and has
  distances to both rays `Delta expit(+-u)` at full relative precision.
- The arc is cut into `panels` Chebyshev-Lobatto panels in `u`; cumulative spectral integration gives
  every quadrature at the nodes at a fixed cost per contact. The arc stops where the angle is within
  `capture` of the ray ahead.
- The rest of the slip runs along the ray, in closed form with the first-order correction in the angle
  `delta = phi - phi_a`: linearising, `delta = delta_c rho^(h'/g)`, `rho = r / r_c = 1 + g x / r_c`
  (`x` the normal impulse since capture, `g`, `h'` at the ray), so the impulse leaves the straight
  line along `n - mu theta_a` by `-mu theta_perp D(x)`, `D = int delta dx`, an elementary function.
  The slip stops (`V_tau = 0`) on the ray if `g < 0` there (stick possible, or resumption along
  `theta0` of (3.6) afterwards); with `g > 0` it slips to the end.
- Milestones (`I1`: `V_n = 0`; `I0`: `Z = V_n - mu |V_tau| = 0`, Theorem 1; the rule's end) are the
  first upward crossings of their conditions: on the arc, a crossing between two nodes refined on the
  panel's interpolant by a fixed number of safeguarded Newton steps; on the ray, the closed-form root
  of the straight phase (`_closed_form`) moved by Newton steps onto the corrected path; after stick,
  the closed form. Each root's last Newton step is taken from a stopped iterate, so its derivative is
  the implicit-function one.

The sines and cosines are polynomials after an argument reduction (`_sincos`: XLA's CPU routines
cost 23 ns per element each in float64, the pair as polynomials 10 ns), the node values are one buffer that every
stage reads (`_materialise_nodes`), and `angle_batch` evaluates a batch in chunks that keep the node
arrays in the cache.

Rows the quadrature cannot be trusted on are flagged `hard` (a complex or real zero of `h` other than
the two rays close to the arc: near the `mu` where the number of rays changes, or a near-double ray;
a self-consistency check `|V_tau| = r` failing; an arc so long or a growth so fast that the panels
cannot resolve it); the caller sends them to the diffrax integration (`_slip_ode`).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ._closed_form import (
    Path,
    Point,
    after_stick_direction,
    at,
    blocks,
    find_compression_end,
    find_end,
    find_min_energy,
    make_phase,
)
from ._custom_types import Mat, Scalar, Vec
from ._restitution import RULE_KINDS, RuleSpec
from ._safe_math import safe_div, safe_norm
from ._slip_angle_numerics import (
    _ROOT_ITERS,
    _arc_distance,
    _cheb,
    _condition,
    _condition_q,
    _deflated,
    _expm1_ratio,
    _ghk,
    _ghk_cs,
    _interp,
    _log1p_ratio,
    _materialise,
    _materialise_nodes,
    _ray_offset,
    _safe_sqrt_any,
    _sincos,
    _u_singularity,
)
from ._slip_ode import _end_form, _form


class AngleOptions(eqx.Module):
    """Options of the slip-angle quadrature.

    - `panels`, `nodes`: Chebyshev-Lobatto panels along the arc and nodes per panel (static).
        Default (`None`) by dtype: 12 panels of 16 nodes in float64, 4 panels of 16 in float32
        (16 nodes vectorise well on the CPU: 12 of 16 ran 9 % faster than 10 of 20, which has
        fewer nodes). Measured on 10,000 random turning contacts against 16 panels of 24: the
        float64 default within 7e-11 relative to `|I|` (99.9 % of the rows within 1e-11; the
        tests hold it to 1e-9 on their harder random contacts), 10 of 20 within 3e-12, 8 of 20
        within 8e-10. In float32 more panels buy nothing (against the float64 solve: median 1e-7
        and 99.9 % of the rows within 1.3e-6 at 4 of 16, 9e-7 at 8 of 16; the largest error,
        2e-4, is the same at every node count: float32 rounding, not the quadrature).
    - `place_panels`, `place_nodes`: the same for the first, coarse pass that places the panels
        (default 4 of 8: it only has to equidistribute the density; 6 of 12 gave the same accuracy
        at a fifth more cost per row).
    - `capture`: the angle to the attracting ray at which the slip is finished along the ray.
    - `grid`: the number of angles on which the rays are bracketed (static).
    - `flag_distance`: a zero of `h` other than the two rays closer than this to the arc (in the
        complex `phi` plane) flags the row hard.
    - `flag_consistency`: the largest `||V_tau| - r| / |V-|` on the nodes before the row is flagged.
    - `grading`: the weight of the nearest complex singularity in the placement of the panels.
    """

    panels: int | None = eqx.field(static=True, default=None)
    place_panels: int = eqx.field(static=True, default=4)
    place_nodes: int = eqx.field(static=True, default=8)
    nodes: int | None = eqx.field(static=True, default=None)
    grid: int = eqx.field(static=True, default=32)
    capture: float = 1e-6
    flag_distance: float = 0.15
    flag_consistency: float = 1e-9
    grading: float = 4.0

    def __check_init__(self):
        for name, least in (
            ("panels", 1),
            ("nodes", 3),
            ("place_panels", 1),
            ("place_nodes", 3),
            ("grid", 8),
        ):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or value < least):
                raise ValueError(
                    f"AngleOptions: {name} must be an integer >= {least} (None: the default by "
                    f"dtype); got {value!r}"
                )


class AngleResult(eqx.Module):
    """The slip-angle solve of one contact: the path record `_assemble` reads, and whether the row is
    hard (to be solved by the diffrax path instead)."""

    path: Path
    hard: Bool[Array, ""]
    where: Float[Array, " 3"]  # per milestone: 0 on the arc, 1 on the ray, 2 after stick
    capture: Float[Array, " 3"]  # (p, r, delta) at the capture point, dimensionless


# --------------------------------------------------------------------------------------------------
# Chebyshev-Lobatto panels (constants, built once in float64 with numpy)


def _kelvin(I, Cn, vn):
    """`V = V- + C I` (2.3) and Kelvin's `E = I . (V- + V) / 2` (2.5) from the impulse's three
    components (scalars or node arrays), written out as sums: under vmap a product with the row's
    3 x 3 matrix is a batched dot that XLA's CPU runs as a kernel of its own (at the nodes and in
    every root-find iteration: about a quarter of the solve, measured), where sums fuse."""
    V = [vn[j] + Cn[j, 0] * I[0] + Cn[j, 1] * I[1] + Cn[j, 2] * I[2] for j in range(3)]
    E = 0.5 * (I[0] * (vn[0] + V[0]) + I[1] * (vn[1] + V[1]) + I[2] * (vn[2] + V[2]))
    return V, E


def _state(I, W, Cn, vn):
    V, E = _kelvin((I[0], I[1], I[2]), Cn, vn)
    return jnp.concatenate([I, W[None], E[None], jnp.stack(V)])


def _to_point(y, iscale, wscale) -> Point:
    return Point(y[:3] * iscale, y[3] * wscale, y[4] * wscale)


def _from_point(pt: Point, Cn, vn) -> Float[Array, " 8"]:
    return _state(pt.I, pt.W, Cn, vn)


# --------------------------------------------------------------------------------------------------
# The solve


def angle_path(
    C: Mat, v: Vec, mu: Scalar, rule: RuleSpec, opts: AngleOptions | None = None
) -> AngleResult:
    """The path of a 3-D contact whose slip direction turns, by quadratures in the slip angle (module
    docstring); the phase after stick (stick, or slip resumed along `theta0` of (3.6)) in closed form.

    **Arguments:**

    - `C`, `v`, `mu`: the contact matrix (2.3), the approach velocity and the friction coefficient of
        one 3-D contact with initial slip (`V_tau- != 0`, `mu > 0`).
    - `rule`: the rule as data.
    - `opts`: [`AngleOptions`][] (default `AngleOptions()`).

    **Returns:**

    An `AngleResult`: the milestones as `_slip_ode.ode_path` returns them, and `hard`, true where the
    quadrature cannot be trusted and the diffrax path must solve the row. Fixed cost, no loop over
    the data; differentiable in forward and reverse mode.
    """
    opts = AngleOptions() if opts is None else opts
    dtype = C.dtype
    wide = dtype == jnp.float64
    P = opts.panels if opts.panels is not None else (12 if wide else 4)
    N = opts.nodes if opts.nodes is not None else 16
    tn, S, bw = _cheb(N, dtype)
    eps = jnp.finfo(dtype).eps
    # dimensionless units (|V-| = 1, tr(C) / 3 = 1): thresholds relative to the data's own scale
    vscale = safe_norm(v)
    cscale = jnp.trace(C) / 3.0
    Cn = C / cscale
    vn = v / vscale
    iscale = vscale / cscale
    wscale = vscale * vscale / cscale
    A, b = Cn[:2, :2], Cn[:2, 2]
    # in float32 the capture angle is kept above sqrt(eps): the angle to the ray is resolved there
    cap = jnp.maximum(jnp.asarray(opts.capture, dtype), jnp.sqrt(eps))

    r0 = safe_norm(vn[:2])
    slipping = r0 > 0
    phi0 = jnp.arctan2(jnp.where(slipping, vn[1], 0.0), jnp.where(slipping, vn[0], 1.0))
    _, h0, _ = _ghk(phi0, A, b, mu)
    sigma = jnp.where(h0 >= 0, 1.0, -1.0).astype(dtype)

    # the rays behind and ahead, and the arc between them
    # both rays in one traced search (half the program)
    a_off, b_off = jax.vmap(lambda d: _ray_offset(phi0, sigma, d, A, b, mu, opts.grid))(
        jnp.stack([sigma, -sigma])
    )
    a_off, b_off = _materialise(a_off, b_off)
    phi_a = phi0 + sigma * a_off
    phi_b = phi0 - sigma * b_off
    delta = a_off + b_off
    # the trigonometric functions of the rays, once for every use below
    psi = 0.5 * (phi_a + phi_b)
    (sa, sb, spsi, shd), (ca, cb, cpsi, chd) = _sincos(jnp.stack([phi_a, phi_b, psi, 0.5 * delta]))
    trig = _materialise(ca, sa, cb, sb, cpsi, spsi, shd, chd)
    (H0, H1, H2), (z3, z4) = _deflated(trig[:6], A, b, mu)

    # the arc in the logistic variable u: phi - phi_b = sigma Delta expit(u), phi_a - phi =
    # sigma Delta expit(-u); it stops at the capture angle (or is empty when phi0 is already there)
    pos_a = jnp.maximum(a_off, 1e-300 if dtype == jnp.float64 else 1e-38)
    pos_b = jnp.maximum(b_off, 1e-300 if dtype == jnp.float64 else 1e-38)
    u0 = jnp.log(pos_b) - jnp.log(pos_a)
    u_end = jnp.log(jnp.maximum(delta - cap, cap)) - jnp.log(cap)
    u1 = jnp.maximum(u0, u_end)

    # row constants of the node evaluation, materialised (`_materialise`)
    ca_, sa_, cb_, sb_, sh, ch, H0, H1, H2, delta, sigma = _materialise(
        *trig[:4], *trig[6:], H0, H1, H2, delta, sigma
    )

    def nodes_on(edges, tn):
        """`(hw, U, 1 - s, cos phi, sin phi, g, m)` at the nodes, `m = dphi/du / h`.

        Four transcendental functions per node (one `exp`, one `sin`, one `cos` here, the `exp` of
        `ln r`): with `alpha = Delta s / 2`, `beta = Delta (1 - s) / 2`, the smaller of the two,
        `gamma`, is computed directly (so distances to the nearer ray keep full relative precision),
        the other as `Delta / 2 - gamma` by the addition formulas, and `phi` from the nearer ray by
        the double-angle formulas. Then `m = -sigma Delta s (1 - s) / (H sin(alpha) sin(beta))`."""
        hw = 0.5 * (edges[1:] - edges[:-1])
        U = edges[:-1, None] + hw[:, None] * (tn[None, :] + 1.0)
        ex = jnp.exp(-jnp.abs(U))
        small = ex / (1.0 + ex)  # min(s, 1 - s)
        big = 1.0 / (1.0 + ex)  # max(s, 1 - s)
        neg = U < 0  # s < 1/2: nearer the ray behind
        sc = jnp.where(neg, big, small)
        gam = 0.5 * delta * small
        sg, cg = _sincos(gam)
        s_other = sh * cg - ch * sg  # sin(Delta / 2 - gamma)
        ratio_small = jnp.where(gam > 0, small / jnp.where(gam > 0, sg, 1.0), 2.0 / delta)
        ratio_big = big / s_other
        c2g = 1.0 - 2.0 * sg * sg
        s2g = 2.0 * sg * cg
        base_c = jnp.where(neg, cb_, ca_)
        base_s = jnp.where(neg, sb_, sa_)
        sgn = jnp.where(neg, sigma, -sigma)
        cphi = base_c * c2g - sgn * base_s * s2g
        sphi = base_s * c2g + sgn * base_c * s2g
        g, _, _ = _ghk_cs(cphi, sphi, A, b, mu)
        Hphi = H0 + H1 * cphi + H2 * sphi
        # dphi/du / h, smooth on the whole arc and free of cancellation near the rays
        m = -sigma * delta * ratio_small * ratio_big / Hphi
        return hw, U, sc, cphi, sphi, g, m

    def cumint_on(hw, f, S):
        """Cumulative integrals from the first edge at every node, panel by panel, of the integrands
        stacked on the leading axis of `f` (`(k, panels, nodes)`): one matrix product for all of
        them (contracting the last axis, so that no transpose is needed)."""
        F = hw[:, None] * (f @ S.T)
        offs = jnp.cumsum(F[..., -1], -1) - F[..., -1]
        return F + offs[..., None]

    # Pass 1 (no gradient: it only places the panels): ln r on the whole arc, where the slip has
    # decayed below `r_stop` (the rest of the slip is then finished along the ray, with an error of
    # the order of r_stop), and the panel edges that equidistribute width, the change of ln r and the
    # nearness of the singularity u_c (the density `1 + |d ln r/du| / 2 + 2 / |u - u_c|`).
    d3, d4 = (jax.lax.stop_gradient(_arc_distance(z, phi0, sigma, a_off, b_off)) for z in (z3, z4))
    x_c, eps_u, sing = jax.lax.stop_gradient(
        _u_singularity(z3, z4, d3, d4, phi0, sigma, a_off, b_off)
    )
    u0s, u1s = jax.lax.stop_gradient((u0, u1))
    P1, N1 = opts.place_panels, opts.place_nodes
    tn1, S1, _ = _cheb(N1, dtype)
    frac1 = jnp.arange(P1 + 1, dtype=dtype) / P1
    hw1, U1, _, _, _, g1, m1 = jax.lax.stop_gradient(nodes_on(u0s + (u1s - u0s) * frac1, tn1))
    gm1, U1 = _materialise_nodes(g1 * m1, U1)  # else each integrand recomputes the nodes
    L1, tv = cumint_on(hw1, jnp.stack([gm1, jnp.abs(gm1)]), S1)
    r_stop = jnp.asarray(1e-13 if dtype == jnp.float64 else 1e-7, dtype)
    # the nodes in order, each panel's first (its predecessor's last) dropped
    keep = np.ones((P1, N1), bool)
    keep[1:, 0] = False
    keep = np.flatnonzero(keep)
    uf, Lf, tvf = (x.reshape(-1)[keep] for x in (U1, L1, tv))
    dead = Lf <= jnp.log(r_stop / r0)
    n_stop = jnp.where(jnp.any(dead), jnp.argmax(dead), uf.shape[0] - 1)
    u_stop = uf[n_stop]
    beta = jnp.where(sing, opts.grading, 0.0)
    psi = uf + 0.5 * tvf + beta * jnp.arcsinh((uf - x_c) / eps_u)
    idx = jnp.arange(uf.shape[0])
    # beyond the stop the density is cut off: the edges fall in [u0, u_stop]
    psi_stop = psi[n_stop]
    span = jnp.where(idx <= n_stop, psi, psi_stop)
    tg = span[0] + (psi_stop - span[0]) * jnp.arange(P + 1, dtype=dtype) / P
    j = jnp.clip(jnp.sum(span[None, :] < tg[:, None], axis=1) - 1, 0, uf.shape[0] - 2)
    wlin = safe_div(tg - span[j], span[j + 1] - span[j], span[j + 1] > span[j], 0.0)
    e_u = uf[j] + jnp.clip(wlin, 0.0, 1.0) * (uf[j + 1] - uf[j])
    e_u = e_u.at[0].set(u0s).at[-1].set(u_stop)
    e_u = jnp.maximum(e_u, jax.lax.cummax(e_u))
    frac = jax.lax.stop_gradient(
        safe_div(e_u - u0s, u_stop - u0s, u_stop > u0s, 0.0).at[-1].set(1.0)
    )
    stopped = jax.lax.stop_gradient(jnp.any(dead))
    # Pass 2: the quadratures on [u0, u_stop]; u_stop is differentiable as the capture angle or
    # as a fixed fraction of the arc (where the slip has died, its position does not matter)
    u_hi = jnp.where(
        stopped,
        u0 + (u1 - u0) * jax.lax.stop_gradient(safe_div(u_stop - u0s, u1s - u0s, u1s > u0s, 0.0)),
        u1,
    )
    edges = u0 + (u_hi - u0) * frac
    hw, U, sc, cphi, sphi, g, m = nodes_on(edges, tn)
    # one buffer for the node values: else each of the three stages below recomputes them
    cphi, sphi, g, m = _materialise_nodes(cphi, sphi, g, m)

    def cumint(f):
        return cumint_on(hw, f, S)

    # three stages, each one matrix product: ln r; then the impulse (from r); then W (from V_n)
    L = cumint(g * m)
    lmax = 60.0 if dtype == jnp.float64 else 30.0
    r = r0 * jnp.exp(jnp.minimum(L, lmax))
    rm = r * m
    It1, It2, p = cumint(jnp.stack([-mu * cphi * rm, -mu * sphi * rm, rm]))
    V, E = _kelvin((It1, It2, p), Cn, vn)
    W = cumint(V[2] * rm)
    # what the root finds interpolate: (I, W); V and E follow from I (2.3), (2.5)
    # (the columns stay separate: a stacked copy of every node value is memory traffic that the
    # root finds, which read one panel, do not need)
    Z = (It1, It2, p, W)  # each (P, N)
    Qf = tuple(x.reshape(P * N) for x in (V[2], r, p, W, E))

    # hard rows: another zero of h near the arc (near-double ray, or the mu where rays trade
    # places), the quadrature inconsistent with itself (|V_tau| from I against r), a growth of the
    # slip the panels cannot resolve
    near = jnp.minimum(d3, d4)
    consistency = jnp.max(jnp.abs(_safe_sqrt_any(V[0] * V[0] + V[1] * V[1]) - r))
    hard = (
        (near < opts.flag_distance)
        | ~(consistency <= jnp.maximum(opts.flag_consistency, 256 * eps))
        | (jnp.max(L) > lmax - 20.0)
        | ~slipping
        # grazing: the milestones crowd into the first sliver of the arc, where the interpolants
        # resolve them only to the arc's own scale
        | (jnp.abs(vn[2]) < 1e-5)
        | (h0 == 0)
        | ~(mu > 0)
        # an ill-conditioned C is the stiff integrator's (tr(C)^3 / det(C) bounds cond(C) above)
        | (jnp.trace(Cn) ** 3 > 1e5 * _det3(Cn))
    )

    # the ray phase: from the capture point along theta_a, with the first-order correction in delta
    yc = _state(jnp.stack([z[-1, -1] for z in Z[:3]]), Z[3][-1, -1], Cn, vn)
    Ic, Wc = yc[:3], yc[3]
    rc = r[-1, -1]
    dc = -sigma * delta * sc[-1, -1]  # phi - phi_a at capture
    ca, sa = ca_, sa_
    th = jnp.stack([ca, sa])
    tp = jnp.stack([-sa, ca])
    g_a, _, _ = _ghk_cs(ca, sa, A, b, mu)
    kappa = mu * jnp.dot(tp, A @ tp)  # = -(h' + g) at the ray
    dg_a = -mu * jnp.dot(tp, A @ th)  # dg/dphi at the ray
    one = jnp.ones((1,), dtype)
    d_ray = jnp.concatenate([-mu * th, one])
    e_ray = jnp.concatenate([-mu * tp, jnp.zeros((1,), dtype)])
    Ce = Cn @ e_ray
    Cd = Cn @ d_ray
    Vc = vn + Cn @ Ic
    tiny = jnp.finfo(dtype).tiny
    rc_pos = rc > 16 * tiny
    rcs = jnp.where(rc_pos, rc, 1.0)
    stops = g_a < 0
    D_stick = dc * rc / kappa
    x_stick = jnp.where(
        stops, safe_div(rc * jnp.cos(dc) + dg_a * D_stick, -g_a, stops, 0.0), jnp.inf
    )
    x_stick = jnp.where(rc_pos, x_stick, jnp.where(stops, 0.0, jnp.inf))

    def ray_state(x):
        """The state at normal impulse `x` past capture (`0 <= x <= x_stick`)."""
        y_ = jnp.maximum(g_a * x / rcs, -1.0 + eps)
        ell = _log1p_ratio(y_) * x / rcs  # ln(rho) / g
        rho_gamma = jnp.exp(-kappa * ell)  # rho^gamma, gamma = -kappa / g
        D = dc * rc * (1.0 - rho_gamma) / kappa
        J = ell * rcs * _expm1_ratio((g_a - kappa) * ell)  # int_0^x rho^gamma
        intD = dc * rc * (x - J) / kappa
        D = jnp.where(rc_pos, D, 0.0)
        intD = jnp.where(rc_pos, intD, 0.0)
        Ix = Ic + d_ray * x + e_ray * D
        Wx = Wc + Vc[2] * x + 0.5 * Cd[2] * x * x + Ce[2] * intD
        return _state(Ix, Wx, Cn, vn)

    y_stick = ray_state(jnp.where(jnp.isfinite(x_stick), x_stick, 0.0))
    pt_c = Point(Ic, Wc, yc[4])
    ray = make_phase(Cn, vn, pt_c, d_ray, x_stick)
    bl = blocks(Cn)
    d2, can_stick = after_stick_direction(bl, mu)
    pt_stick = Point(y_stick[:3], y_stick[3], y_stick[4])
    tail = make_phase(Cn, vn, pt_stick, d2, jnp.asarray(jnp.inf, dtype))

    def on_arc(a):
        """The first upward crossing of the condition `a` on the arc: `(found, y)`."""
        F = _condition_q(a, Qf)
        up = (F[:-1] < 0) & (F[1:] >= 0)
        already = F[0] >= 0
        found = jnp.any(up) | already
        j = jnp.argmax(up)
        k = j // N
        i = jnp.minimum(j % N, N - 2)
        vals = jnp.stack([z[k] for z in Z], axis=-1)  # the panel's (N, 4) node values

        def state_at(t, vals):
            z = _interp(vals, t, tn, bw)
            return _state(z[:3], z[3], Cn, vn)

        def cond(t, vals, a):
            return _condition(a, state_at(t, vals))

        def with_slope(t, vals, a):
            return jax.jvp(lambda t: cond(t, vals, a), (t,), (jnp.ones_like(t),))

        # the bracket is refined on the interpolant of the condition's values at the panel's nodes
        # (the condition is analytic along the arc); the last Newton step, on the interpolated
        # state, gives the implicit-function derivative
        Fk = jax.lax.stop_gradient(F.reshape(P, N)[k])

        def cond_scalar(t):
            return _interp(Fk[:, None], t, tn, bw)[0]

        def body(_, state):
            # Illinois' regula falsi: superlinear, and never leaves the bracket
            lo, hi, f_lo, f_hi, side = state
            t = lo - f_lo * safe_div(hi - lo, f_hi - f_lo, f_hi > f_lo, 0.0)
            t = jnp.clip(t, lo, hi)
            f = cond_scalar(t)
            left = f < 0
            f_hi = jnp.where(left & (side == 1), 0.5 * f_hi, f_hi)
            f_lo = jnp.where(~left & (side == -1), 0.5 * f_lo, f_lo)
            lo, f_lo = jnp.where(left, t, lo), jnp.where(left, f, f_lo)
            hi, f_hi = jnp.where(left, hi, t), jnp.where(left, f_hi, f)
            return lo, hi, f_lo, f_hi, jnp.where(left, 1, -1).astype(jnp.int32)

        lo, hi = tn[i], tn[i + 1]
        init = jax.lax.stop_gradient((lo, hi, F[j], F[j + 1], jnp.zeros((), jnp.int32)))
        lo, hi, f_lo, f_hi, _ = jax.lax.fori_loop(0, _ROOT_ITERS, body, init)
        t = jnp.where(-f_lo < f_hi, lo, hi)
        t = jax.lax.stop_gradient(t)
        f, df = with_slope(t, vals, a)
        t = t - safe_div(f, jax.lax.stop_gradient(df), df > 0, 0.0)
        y = jnp.where(
            already, _state(jnp.zeros(3, dtype), jnp.zeros((), dtype), Cn, vn), state_at(t, vals)
        )
        return found, y

    def on_ray(a, x_lin, ok_lin):
        """The root of `a` on the corrected ray phase, from the straight phase's root `x_lin`."""
        x_lin = jnp.where(ok_lin, x_lin, 0.0)

        def f(x):
            return jax.jvp(lambda x: _condition(a, ray_state(x)), (x,), (jnp.ones_like(x),))

        v, dv = f(x_lin)
        x = x_lin - safe_div(v, dv, dv > 0, 0.0)
        xs = jax.lax.stop_gradient(x)
        v, dv = f(xs)
        x = xs - safe_div(v, jax.lax.stop_gradient(dv), dv > 0, 0.0)
        return ray_state(x)

    z = jnp.zeros((), dtype)
    o = jnp.ones((), dtype)
    a_1 = _form([o, z, z, z, z, z], dtype)  # I1: V_n = 0
    a_0 = _form([o, -mu, z, z, z, z], dtype)  # I0: Z = V_n - mu |V_tau| = 0

    def milestone(ys, stage):
        """Milestone `stage` (0: I1, 1: I0, 2: the rule's end) as the first crossing on the arc, else
        on the ray, else after stick. One scanned body for the three: one traced root find."""
        y1, y0 = ys[0], ys[1]
        P1, P0 = Point(y1[:3], y1[3], y1[4]), Point(y0[:3], y0[3], y0[4])
        a = jnp.select([stage == 0, stage == 1], [a_1, a_0], _end_form(rule, vn, y1, y0, dtype))

        def found(ph):
            cands = (find_compression_end(ph), find_min_energy(ph), find_end(ph, rule, vn, P1, P0))
            x = jnp.select([stage == 0, stage == 1], [c.x for c in cands[:2]], cands[2].x)
            ok = jnp.select([stage == 0, stage == 1], [c.ok for c in cands[:2]], cands[2].ok)
            return x, ok

        arc_found, y_arc = on_arc(a)
        x_r, ok_r = found(ray)
        y_ray = on_ray(a, x_r, ok_r)
        x_t, _ = found(tail)
        y_tail = _from_point(at(tail, x_t), Cn, vn)
        y = jnp.where(arc_found, y_arc, jnp.where(ok_r, y_ray, y_tail))
        seg = jnp.where(arc_found, 0.0, jnp.where(ok_r, 1.0, 2.0)).astype(dtype)
        return ys.at[stage].set(y), seg

    ys, segs = jax.lax.scan(milestone, jnp.zeros((3, 8), dtype), jnp.arange(3))
    y1, y0, y2 = ys[0], ys[1], ys[2]
    anchor = jnp.where(rule.kind == RULE_KINDS["ivanov"], y0, y1)
    y2 = jnp.where(rule.k == 0, anchor, y2)

    p_stick = jnp.where(stops, y_stick[2] * iscale, jnp.inf)
    path = Path(
        _to_point(y1, iscale, wscale),
        _to_point(y0, iscale, wscale),
        _to_point(y2, iscale, wscale),
        p_stick,
        can_stick,
    )
    return AngleResult(path, hard, segs, jnp.stack([yc[2], rc, dc]))


def _det3(M):
    return (
        M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
        - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
        + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0])
    )


def angle_batch(
    C: Float[Array, "n 3 3"],
    v: Float[Array, "n 3"],
    mu: Float[Array, " n"],
    rule: RuleSpec,
    opts: AngleOptions | None = None,
    chunk: int = 512,
) -> AngleResult:
    """[`angle_path`][] over a batch, computed `chunk` rows at a time.

    `jax.vmap(angle_path)` over `n` rows keeps about 300 kB per row of intermediate arrays (the node
    values of every quadrature): at `n = 1e4` they are streamed through main memory between the
    kernels. In chunks (`jax.lax.map` over vmapped blocks, the batch padded to a multiple of
    `chunk` with copies of its first row, so that one program serves every block) they stay in the
    cache. The result is the same row by row.

    **Arguments:**

    - `C`, `v`, `mu`: `n` contacts as [`angle_path`][] takes them, stacked on a leading axis.
    - `rule`: the rule as data, each field a scalar or one value per row.
    - `opts`: [`AngleOptions`][].
    - `chunk`: rows per block (static).

    **Returns:**

    The `AngleResult` of every row, stacked on a leading axis of length `n`.
    """
    n = C.shape[0]
    kind = jnp.broadcast_to(jnp.asarray(rule.kind), (n,))
    k = jnp.broadcast_to(jnp.asarray(rule.k, C.dtype), (n,))
    chunk = max(1, min(chunk, n))
    m = -(-n // chunk) * chunk

    def blocks_of(x):
        pad = jnp.broadcast_to(x[:1], (m - n,) + x.shape[1:])
        return jnp.concatenate([x, pad]).reshape((m // chunk, chunk) + x.shape[1:])

    def block(xs):
        Cb, vb, mub, kindb, kb = xs
        return jax.vmap(lambda C, v, mu, kd, k: angle_path(C, v, mu, RuleSpec(kd, k), opts))(
            Cb, vb, mub, kindb, kb
        )

    out = jax.lax.map(block, tuple(blocks_of(x) for x in (C, v, mu, kind, k)))
    return jax.tree_util.tree_map(lambda y: y.reshape((m,) + y.shape[2:])[:n], out)
