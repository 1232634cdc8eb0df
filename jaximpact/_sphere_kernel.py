"""A sphere on a fixed plane in closed form: a few scalar formulas per row, one fused loop (issue 12).

The sphere's `C = diag(k, k, q)` (`q = 1/m`, `k = 1/m + R^2/J`, `k = q` for a particle) is isotropic
tangentially and has no coupling `c`, so the general two-phase closed form (`_closed_form`) reduces
to scalar formulas in the normal impulse `p` (docs/PAPER_NOTES.md, traps 2-4):

- the slip direction `theta = V_tau- / |V_tau-|` never turns (3.6 has no other root: `c = 0`), and
  friction can always hold once slip stops (`|K^-1 c| = 0 <= mu`), at `L1 = |V_tau-| / (mu k)`;
- the normal motion does not feel friction: `V_n(p) = V_n- + q p` and `W(p) = V_n- p + q p^2 / 2`
  on both phases, so the compression ends at `p1 = m |V_n-|` (`I1`), and Newton's, Poisson's and
  Stronge's rules all end at `p2 = (1 + coefficient) p1` (section 5 of the paper);
- the tangential impulse is `I_tau = -clip(V_tau- / k, mu p)` (a vector clipped to length `mu p`):
  slip while `mu k p < |V_tau-|`, then stick;
- `Z(p) = V_n(p) - mu |V_tau(p)|` (2.8) is `Z_a + phi1 p`, `Z_a = V_n- - mu |V_tau-|`,
  `phi1 = q + mu^2 k`, while slipping and `V_n(p)` in stick, so the energy minimum `I0` (Theorem 1)
  and Ivanov's end (4.1) are roots of linear and quadratic polynomials, as in `_closed_form`.

Written for XLA's CPU backend, which makes one loop per output array and ends a loop at every
division used twice (it does not fuse a division into a consumer that reads it more than once):
every division here is a `safe_div` (its only user is the select that guards it, and the select is
cheap to share), the sine, cosine and arctangent are polynomials (`sincos_deg`, `atan2_deg`:
libm's scalar calls cost more than the rest of the kernel together), and `pack` returns several
outputs of one loop as one variadic reduction. Values agree with the general `solve` to rounding.
"""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Bool, Float, Int

from ._safe_math import safe_div, safe_sqrt
from ._solution import Status

_NONFINITE = int(Status.nonfinite_input._value)  # pyright: ignore
_NOT_PD = int(Status.c_not_positive_definite._value)  # pyright: ignore
_NEGATIVE_MU = int(Status.negative_mu._value)  # pyright: ignore
_OUT_OF_RANGE = int(Status.coefficient_out_of_range._value)  # pyright: ignore
_NO_IMPACT = int(Status.no_impact._value)  # pyright: ignore
_OVERFLOW = int(Status.overflow._value)  # pyright: ignore
_APPROACHING = int(Status.still_approaching._value)  # pyright: ignore
_INVALID_INPUT = int(Status.invalid_input._value)  # pyright: ignore

# --------------------------------------------------------------------------------------------------
# Elementary functions as polynomials (Cephes' minimax coefficients, as in Go's `math` package:
# relative error about 1e-16 on the reduced ranges). Under `jit` they are multiply-adds that XLA
# vectorises and fuses; `jnp.sin` and `jnp.arctan2` are scalar libm calls on the CPU (measured on
# this 2-core machine: 40 M/s for a sine alone against 1 G/s for a degree-13 polynomial).

_SIN = (
    1.58962301576546568060e-10,
    -2.50507477628578072866e-8,
    2.75573136213857245213e-6,
    -1.98412698295895385996e-4,
    8.33333333332211858878e-3,
    -1.66666666666666307295e-1,
)
_COS = (
    -1.13585365213876817300e-11,
    2.08757008419747316778e-9,
    -2.75573141792967388112e-7,
    2.48015872888517045348e-5,
    -1.38888888888730564116e-3,
    4.16666666666665929218e-2,
)
_ATAN_P = (
    -8.750608600031904122785e-01,
    -1.615753718733365076637e01,
    -7.500855792314704667340e01,
    -1.228866684490136173410e02,
    -6.485021904942025371773e01,
)
_ATAN_Q = (
    1.0,
    2.485846490142306297962e01,
    1.650270098316988542046e02,
    4.328810604912902668951e02,
    4.853903996359136964868e02,
    1.945506571482613964425e02,
)
_DEG = math.pi / 180.0


def _horner(coefs, z):
    out = jnp.asarray(coefs[0], z.dtype) * jnp.ones_like(z)
    for c in coefs[1:]:
        out = out * z + c
    return out


def _sincos_deg(a):
    # Reduced to [0, 45] degrees by symmetry: 90 - a is exact for a in [45, 90] (Sterbenz), so
    # cos(90) is exactly 0 (libm's cos(pi / 2) is 6e-17: pi / 2 is not a double).
    reflect = a > 45
    x = jnp.where(reflect, 90 - a, a) * _DEG
    z = x * x
    s = x + x * z * _horner(_SIN, z)
    c = 1 - 0.5 * z + z * z * _horner(_COS, z)
    return jnp.where(reflect, c, s), jnp.where(reflect, s, c)


@jax.custom_jvp
def sincos_deg(a: Float[Array, ""]) -> tuple[Float[Array, ""], Float[Array, ""]]:
    """`(sin a, cos a)` of an angle `a` in degrees, for `a` in `[0, 90]` (outside it the values are
    not the sine and cosine: the sphere's domain is `[0, 90]`, and rows outside it are invalid)."""
    return _sincos_deg(a)


@sincos_deg.defjvp
def _sincos_deg_jvp(primals, tangents):
    (a,), (da,) = primals, tangents
    s, c = _sincos_deg(a)
    return (s, c), (c * (_DEG * da), -s * (_DEG * da))


def _exponent_scale(x):
    """A power of two `2^-e` with `x 2^-e` in `[1, 2)` for finite `x > 0` (an exact, cheap scale:
    bit operations, no division); 1 elsewhere."""
    dtype = x.dtype
    if dtype == jnp.float64:
        ints, bias, mant = jnp.int64, 1023, 52
    else:
        ints, bias, mant = jnp.int32, 127, 23
    bits = lax.bitcast_convert_type(x, ints)
    e = (bits >> mant) & (2 * bias + 1)  # the biased exponent
    # 2^-(e - bias) has the biased exponent 2 bias - e; kept inside the normal range
    inv = jnp.clip(2 * bias - e, 1, 2 * bias)
    scale = lax.bitcast_convert_type((inv << mant).astype(ints), dtype)
    ok = (x > 0) & jnp.isfinite(x)
    return jnp.where(ok, scale, jnp.ones_like(x))


def _atan2_deg(y, x):
    ax = jnp.abs(x)
    big = jnp.maximum(y, ax)
    small = jnp.minimum(y, ax)
    # scaled by a power of two (exact) so that the homogeneous polynomials below cannot overflow
    sc = _exponent_scale(big)
    big, small = big * sc, small * sc
    # atan(r), r = small / big in [0, 1]: t = r on [0, 0.66], else t = (r - 1) / (r + 1) and
    # pi/4 + atan(t). With t = n / d, atan(t) = t + t z P(z) / Q(z), z = t^2, is written as one
    # quotient of homogeneous polynomials in (n, d): one division, used once.
    low = small <= 0.66 * big
    n = jnp.where(low, small, small - big)
    d = jnp.where(low, big, small + big)
    n2, d2 = n * n, d * d
    # d^8 P(z) and d^10 Q(z) by Horner's rule in n^2 with powers of d^2 (P, Q of degrees 4, 5)
    P = jnp.zeros_like(n)
    for i, c in enumerate(_ATAN_P):
        P = P * n2 + c * d2**i
    Q = jnp.zeros_like(n)
    for i, c in enumerate(_ATAN_Q):
        Q = Q * n2 + c * d2**i
    ok = d > 0
    at = safe_div(n * (Q + n2 * P), d * Q, ok, 0.0)
    at = jnp.where(low, at, at + math.pi / 4)
    ang = jnp.where(y > ax, math.pi / 2 - at, at)
    ang = jnp.where(x < 0, math.pi - ang, ang)
    return ang / _DEG


@jax.custom_jvp
def atan2_deg(y: Float[Array, ""], x: Float[Array, ""]) -> Float[Array, ""]:
    """`arctan2(y, x)` in degrees for `y >= 0` (the angle of a rebound from the normal, in
    `[0, 180]`); `atan2_deg(0, 0) = 0`."""
    return _atan2_deg(y, x)


@atan2_deg.defjvp
def _atan2_deg_jvp(primals, tangents):
    (y, x), (dy, dx) = primals, tangents
    r2 = x * x + y * y
    ok = r2 > 0
    dang = safe_div(x * dy - y * dx, r2, ok, 0.0) / _DEG
    return _atan2_deg(y, x), dang


# --------------------------------------------------------------------------------------------------
# The kernel


class SphereImpact(NamedTuple):
    """One row of a sphere's impact on a fixed plane (components in the frame `(x, y, z)`, the
    contact frame `(t1, t2, n)`; a planar row has no `y` components: `tangential` of length 1).

    The contact-level fields are those of [`jaximpact.Solution`][], already masked as `solve` masks
    them (an invalid row NaN, a row without impact the identity); `status` is `solve`'s code for the
    row (`invalid_input` outside the sphere's domain: the approach, or a body that is not > 0)."""

    status: Int[Array, ""]
    impulse_t: tuple  # the tangential impulse components
    impulse_n: Float[Array, ""]
    v_plus_t: tuple
    v_plus_n: Float[Array, ""]
    v_minus_t: tuple  # the contact velocity before the impact
    v_minus_n: Float[Array, ""]
    energy_change: Float[Array, ""]
    energy_change_integral: Float[Array, ""]
    normal_work: Float[Array, ""]
    p_compression: Float[Array, ""]
    p_min_energy: Float[Array, ""]
    p_end: Float[Array, ""]
    p_stick: Float[Array, ""]
    stuck: Bool[Array, ""]
    reversed: Bool[Array, ""]
    newton: Float[Array, ""]
    poisson: Float[Array, ""]
    stronge: Float[Array, ""]
    ivanov: Float[Array, ""]
    velocity: tuple  # the centre's velocity after the impact (x, y, z)
    spin: tuple  # the angular velocity after the impact (x, y, z)
    observables: dict  # the five observables (`jaximpact.OBSERVABLES`), NaN where unmeasured


def approach_outside(angle_deg, speed):
    """Per row: a finite approach outside the sphere's domain, the data files' (an angle outside
    `[0, 90]` degrees from the normal, or a negative speed; 90 degrees and speed 0 are no impact)."""
    finite = jnp.isfinite(angle_deg) & jnp.isfinite(speed)
    return finite & ~((angle_deg >= 0) & (angle_deg <= 90) & (speed >= 0))


def body_outside(m, R, J, particle: bool):
    """Per row: a finite radius, mass or (unless `particle`) moment of inertia that is not > 0, a
    body outside the sphere's domain (`invalid_input`; `sphere_rebound` raises where it is concrete).
    Non-finite values are `solve`'s `nonfinite_input` instead."""
    finite = jnp.isfinite(m) & jnp.isfinite(R)
    ok = (m > 0) & (R > 0)
    if not particle:
        finite = finite & jnp.isfinite(J)
        ok = ok & (J > 0)
    return finite & ~ok


def sphere_impact(
    angle_deg,
    speed,
    spin: tuple,
    mu,
    kind,
    coef,
    m,
    R,
    J,
    *,
    lo,
    hi,
    rtol,
    particle: bool,
    planar: bool,
) -> SphereImpact:
    """The impact of a sphere (mass `m`, radius `R`, moment of inertia `J`) on the fixed plane
    `z = 0` (`jaximpact.sphere_rebound`'s scene), in closed form, for one row of scalars.

    **Arguments:**

    - `angle_deg`, `speed`: the approach (degrees from the normal, `[0, 90]`; speed `>= 0`).
    - `spin`: the angular velocity before impact `(w_x, w_y, w_z)` (Python zeros allowed).
    - `mu`: the friction coefficient, or `None` (statically frictionless, as `solve(mu=None)`).
    - `kind`: the rule, a Python int (static: 0 Newton, 1 Poisson, 2 Stronge, 3 Ivanov) or an
      integer array; `coef` its coefficient, `lo` and `hi` its admissible range.
    - `rtol`: `solve`'s `rtol` (it scales the allowance before `V_n+ < 0` counts as approaching).
    - `particle`: no rotation (`k = 1/m`, spin ignored); `planar`: spin about `y` only (the contact
      has one tangent, `solve`'s 2x2 case), else the 3-D contact.

    **Returns:** a `SphereImpact`.
    """
    dtype = jnp.result_type(angle_deg)
    eps = jnp.finfo(dtype).eps
    nan = jnp.asarray(jnp.nan, dtype)
    zero = jnp.zeros((), dtype)
    frictionless = mu is None
    wx, wy, wz = (jnp.asarray(x, dtype) for x in spin)
    if particle:
        wx = wy = wz = zero

    # ---- the approach and the contact (1.2), (2.3)
    sa, ca = sincos_deg(angle_deg)
    outside = approach_outside(angle_deg, speed) | body_outside(m, R, J, particle)
    vx = speed * sa
    vz = jnp.where(angle_deg == 90, 0.0, -speed * ca)  # grazing: exactly no impact
    # (each division a `safe_div`: used once, by its guard; module docstring)
    q = safe_div(jnp.ones((), dtype), m, m != 0, jnp.inf)
    k = q if particle else q + safe_div(R * R, J, J != 0, jnp.inf)
    Vt = (vx - R * wy,) if planar else (vx - R * wy, R * wx)
    Vn = vz

    # ---- validation, as `solve` validates C = diag(k, (k,) q), V, mu and the coefficient
    finite = jnp.isfinite(k) & jnp.isfinite(q) & jnp.isfinite(Vn) & jnp.isfinite(coef)
    for x in Vt:
        finite = finite & jnp.isfinite(x)
    if not frictionless:
        finite = finite & jnp.isfinite(mu)
    if planar:
        pd = (k > 0) & (k * q > 0)
    else:
        pd = (k > 0) & (k * k > 0) & (k * (k * q) > 0)
    mu_ok = jnp.asarray(True) if frictionless else mu >= 0
    k_ok = (coef >= lo) & (coef <= hi)
    code = jnp.where(
        ~finite,
        _NONFINITE,
        jnp.where(
            ~pd, _NOT_PD, jnp.where(~mu_ok, _NEGATIVE_MU, jnp.where(~k_ok, _OUT_OF_RANGE, 0))
        ),
    )
    code = jnp.where(outside, _INVALID_INPUT, code)
    invalid = code != 0
    no_impact = (~invalid) & (Vn >= 0)
    bad = invalid | no_impact
    solved = ~bad

    # A bad row's values are replaced below; its derivatives are cut at the inputs (as in `solve`:
    # the select keeps the value, so the forward program does not change).
    def guard(x):
        return jnp.where(bad, lax.stop_gradient(x), x)

    Vt_g = tuple(guard(x) for x in Vt)
    Vn_g = guard(Vn)
    k_g, q_g, m_g = guard(k), guard(q), guard(jnp.asarray(m, dtype))
    c = guard(coef)
    mu_g = zero if frictionless else guard(mu)

    # ---- the path: p1, p0, p2 (module docstring)
    if planar:
        s = jnp.abs(Vt_g[0])
    else:
        s = safe_sqrt(Vt_g[0] * Vt_g[0] + Vt_g[1] * Vt_g[1])
    slipping = s > 0
    muk = mu_g * k_g
    mus = mu_g * s
    p1 = -Vn_g * m_g
    phi1 = q_g + jnp.where(slipping, mu_g * mu_g * k_g, 0.0)
    Za = Vn_g - mus
    tol = 1 + 16 * eps

    def slips_at(p):  # p <= L1 (up to a few ulps, as `_closed_form._inside`)
        return muk * p <= s * tol

    # slip stops at L1 = s / (mu k): inf without friction while slipping, 0 without slip
    stops_ever = slipping & (muk > 0)
    L1 = jnp.where(stops_ever, safe_div(s, muk, stops_ever), jnp.where(slipping, jnp.inf, 0.0))
    L1f = jnp.where(jnp.isfinite(L1), L1, 0.0)
    # the energy minimum: in slip where Z = Za + phi1 p reaches 0 before L1, else V_n = 0 in stick
    p0_slip = safe_div(-Za, phi1, phi1 > 0)
    min_in_slip = slipping & ((muk * (-Za) <= s * phi1 * tol) | (muk <= 0))
    p0 = jnp.where(min_in_slip, p0_slip, p1)
    # E and Z at L1 (the start of stick), and E at the minimum (Theorem 1)
    EL = Za * L1f + 0.5 * phi1 * L1f * L1f
    ZL = Vn_g + q_g * L1f
    E0_slip = 0.5 * Za * p0_slip
    E0_stick = EL - 0.5 * m_g * ZL * ZL
    E0 = jnp.where(min_in_slip, E0_slip, E0_stick)

    def ivanov_end():
        target = (1 - c * c) * E0
        # the minimum in slip: p0 (1 + eta) while slip lasts, else the quadratic after L1
        endA = (1 + c) * safe_div(-Za, phi1, phi1 > 0)
        delta = jnp.maximum(target - EL, 0.0)
        denA = ZL + safe_sqrt(ZL * ZL + 2 * q_g * delta)
        afterA = L1f + safe_div(2 * delta, denA, denA > 0)
        pA = jnp.where(slips_at(endA), endA, afterA)
        # the minimum in stick: p1 + eta sqrt(-2 E0 / q) while past L1, else (eta < 0) the
        # quadratic of the slip phase before the minimum
        endB = p1 + c * safe_sqrt(-2 * m_g * E0_stick)
        discB = Za * Za + 2 * phi1 * jnp.minimum(target, 0.0)
        denB = Za - safe_sqrt(discB)
        beforeB = safe_div(2 * jnp.minimum(target, 0.0), denB, denB < 0)
        pB = jnp.where((endB >= L1f) | (c >= 0), endB, beforeB)
        return jnp.where(min_in_slip, pA, pB)

    nps_end = (1 + c) * p1
    if isinstance(kind, int):
        p2 = ivanov_end() if kind == 3 else nps_end
    else:
        p2 = jnp.where(kind == 3, ivanov_end(), nps_end)

    # ---- the impulse, the velocities, the energy (2.5) and the path integrals (2.10), (4.2)
    if planar:
        bound = mu_g * p2
        It = (-jnp.clip(safe_div(Vt_g[0], k_g, k_g > 0), -bound, bound),)
        bound0 = mu_g * p0
        I0t = (-jnp.clip(safe_div(Vt_g[0], k_g, k_g > 0), -bound0, bound0),)
    else:
        # I_tau = -V_tau min(1/k, mu p / s): along -theta, clipped (stick: -V_tau / k, whose
        # derivative at V_tau = 0 is the right one)
        inv_k = safe_div(jnp.ones((), dtype), k_g, k_g > 0)
        g = jnp.where(slips_at(p2) & slipping, safe_div(mu_g * p2, s, slipping), inv_k)
        It = tuple(-x * g for x in Vt_g)
        g0 = jnp.where(slips_at(p0) & slipping, safe_div(mu_g * p0, s, slipping), inv_k)
        I0t = tuple(-x * g0 for x in Vt_g)
    Vpt = tuple(x + k_g * i for x, i in zip(Vt_g, It))
    Vpn = Vn_g + q_g * p2
    dT = 0.5 * (sum((x + y) * i for x, y, i in zip(Vt_g, Vpt, It)) + (Vn_g + Vpn) * p2)
    W_end = Vn_g * p2 + 0.5 * q_g * p2 * p2
    W1 = Vn_g * p1 + 0.5 * q_g * p1 * p1
    x2 = p2 - L1f
    E_end = jnp.where(
        slips_at(p2),
        Za * p2 + 0.5 * phi1 * p2 * p2,
        EL + ZL * x2 + 0.5 * q_g * x2 * x2,
    )
    E0_kelvin = (
        Vn_g * p0
        + sum(x * i for x, i in zip(Vt_g, I0t))
        + 0.5 * (q_g * p0 * p0 + k_g * sum(i * i for i in I0t))
    )
    if frictionless:
        stops = jnp.asarray(False)
    else:
        stops = jnp.isfinite(L1) & (L1 <= p2 * (1 + 8 * eps))
    p_stick = jnp.where(stops, L1, nan)
    stuck = stops & (mu_g >= 0) if not frictionless else stops
    newton = safe_div(Vpn, -Vn_g, Vn_g < 0, jnp.nan)
    poisson = safe_div(p2, p1, p1 > 0, jnp.nan) - 1.0
    r_s = safe_div(W_end - W1, -W1, W1 < 0, jnp.nan)
    stronge = jnp.where(jnp.isfinite(r_s), jnp.sign(p2 - p1) * safe_sqrt(jnp.abs(r_s)), jnp.nan)
    r_i = safe_div(dT - E0_kelvin, -E0_kelvin, E0_kelvin < 0, jnp.nan)
    ivanov = jnp.where(jnp.isfinite(r_i), jnp.sign(p2 - p0) * safe_sqrt(jnp.abs(r_i)), jnp.nan)

    # ---- outcomes of valid inputs that are not a success (as `solve`)
    ok = jnp.isfinite(p2) & jnp.isfinite(Vpn) & jnp.isfinite(dT) & jnp.isfinite(E_end)
    ok = ok & jnp.isfinite(W_end)
    for i, v in zip(It, Vpt):
        ok = ok & jnp.isfinite(i) & jnp.isfinite(v)
    overflow = solved & ~ok
    Vnorm = safe_sqrt(Vn * Vn + sum(x * x for x in Vt))
    slack = jnp.maximum(64 * eps, 100 * rtol) * Vnorm
    approaching = solved & ~overflow & (Vpn < -slack)
    status = jnp.where(
        bad,
        jnp.where(invalid, code, _NO_IMPACT),
        jnp.where(overflow, _OVERFLOW, jnp.where(approaching, _APPROACHING, 0)),
    )

    def field(x, at_rest):
        return jnp.where(invalid, nan, jnp.where(no_impact, at_rest, x))

    def coefficient(x):
        return jnp.where(bad, nan, x)

    It = tuple(field(i, zero) for i in It)
    In = field(p2, zero)
    Vpt = tuple(field(v, v0) for v, v0 in zip(Vpt, Vt))
    Vpn = field(Vpn, Vn)

    # ---- the sphere after the impact, and what an experiment measures (`_observables`)
    Ix = It[0]
    Iy = zero if planar else It[1]
    ux, uy, uz = vx + Ix * q, Iy * q, vz + In * q
    # outside the domain the approach itself is undefined (as `solve` sees it: NaN)
    ux, uy, uz = (jnp.where(outside, nan, u) for u in (ux, uy, uz))
    if particle:
        ox, oy, oz = wx, wy, wz
        T_minus = 0.5 * m * (vx * vx + vz * vz)
    else:
        ox = wx + safe_div(R * Iy, J, J != 0, jnp.nan)
        oy, oz = wy - safe_div(R * Ix, J, J != 0, jnp.nan), wz
        T_minus = 0.5 * m * (vx * vx + vz * vz) + 0.5 * J * (wx * wx + wy * wy + wz * wz)
    dT_m = field(dT, zero)
    unmeasured = (Vn >= 0) | outside | invalid
    measured = ~unmeasured
    if planar and not particle:
        spin_norm = jnp.abs(oy)  # the other components are 0: sqrt(oy^2) exactly
    else:
        spin_norm = safe_sqrt(ox * ox + oy * oy + oz * oz)
    obs = {
        "normal_cor": safe_div(-uz, vz, measured, jnp.nan),
        "tangential_cor": safe_div(ux, vx, measured & (vx != 0), jnp.nan),
        "loss_coefficient": safe_div(-dT_m, T_minus, measured, jnp.nan),
        "rebound_spin_rad_s": jnp.where(measured, spin_norm, nan),
        "rebound_angle_deg": jnp.where(
            measured, atan2_deg(jnp.abs(ux) if planar else safe_sqrt(ux * ux + uy * uy), uz), nan
        ),
    }
    return SphereImpact(
        status=status,
        impulse_t=It,
        impulse_n=In,
        v_plus_t=Vpt,
        v_plus_n=Vpn,
        v_minus_t=Vt,
        v_minus_n=Vn,
        energy_change=dT_m,
        energy_change_integral=field(E_end, zero),
        normal_work=field(W_end, zero),
        p_compression=field(p1, zero),
        p_min_energy=field(p0, zero),
        p_end=In,
        p_stick=coefficient(p_stick),
        stuck=stuck & ~bad,
        reversed=jnp.zeros((), bool),
        newton=coefficient(newton),
        poisson=coefficient(poisson),
        stronge=coefficient(stronge),
        ivanov=coefficient(ivanov),
        velocity=(ux, uy, uz),
        spin=(ox, oy, oz),
        observables=obs,
    )
