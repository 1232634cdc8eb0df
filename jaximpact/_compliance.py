"""Tangential compliance: a Hertz-Mindlin (or linear-spring) contact with Coulomb friction, integrated
in time.

The rigid model (the rest of the package) has no contact deformation: below the angle of gross sliding
a sphere sticks and leaves with the tangential COR of rolling (5/7 for a solid sphere). A real contact
stores elastic energy in its tangential deformation, and that energy comes back: the contact point's
tangential velocity can reverse. This module is the compliant contact of discrete-element (DEM)
simulations, with the rigid bodies' inverse effective mass `C` (2.3). This module is the compliant
solve (the equations below, the phases and their events, the solution); the contact laws
([`jaximpact.HertzMindlin`][], [`jaximpact.LinearSpring`][], their names) are `_compliance_laws`'s,
re-exported here.

**Equations.** In the contact frame `(t1, t2, n)` (or `(t, n)`), `V = V- + C I` (`V_n- < 0`), and in time

    dI/dt = F = (F_t, F_n),    d delta / dt = -V_n,    d xi / dt = V_tau   (stick),

with `delta` the approach and `xi` the tangential elongation of the contact spring.

- Normal force, loading (`V_n < 0`): `F_n = k delta^m`, `m = 3/2` (Hertz) or `m = 1` (linear spring).
- Unloading (after the maximum approach `delta_max`): `F_n = k eta*^(-2m) (delta - delta_p)^m`, with
  the residual approach `delta_p = (1 - eta*^2) delta_max`. The force is continuous at `delta_max`,
  and the unloading work is exactly `eta*^2` times the loading work: Stronge's energetic coefficient
  (4.3) for the normal force alone. `eta* = 1` is elastic. The contact ends when `F_n = 0`
  (`delta = delta_p`).
- Tangential stiffness (Mindlin): `k_t = kappa dF_n/d delta` of the current branch, `kappa = k_t / k_n'`
  the stiffness ratio. For Hertz-Mindlin `k_t = 8 G* a`, `k_n' = 2 E* a`, `a = sqrt(R delta)`, so
  `kappa = 4 G* / E*` (`2 (1 - nu) / (2 - nu)` for a sphere on a rigid plane or on a plane of its own
  material) and `k_t ~ sqrt(delta)` on loading, `~ sqrt(delta - delta_p)` on unloading (the contact
  radius of the unloading Hertz law); for the linear spring `k_t = kappa k` on loading and
  `kappa k / eta*^2` on unloading, constant on each (both laws coincide with the elastic ones for
  `eta* = 1`). Taking the branch's own slope keeps `mu F_n / k_t = mu (delta - offset) / (kappa m)`
  linear on both branches: the tangential spring unloads with the normal one and nothing is stiff
  at the separation.
- Coulomb limit: `|F_t| <= mu F_n`. Where the spring would exceed it, the elongation is cut back to
  the limit (slip, with `F_t = mu F_n e`, `e` the spring's direction, which follows the sliding
  velocity); it sticks again when the spring's force would fall back below the limit.

**Which DEM variant.** With `k_t` depending on `delta`, the tangential law is not unique. We implement
the *incremental* law while the normal force loads (`dF_t = -k_t dxi`: a stiffer contact does not
re-stress what is already stored) and the *scaled* law while it unloads (`F_t = -k_t xi`, `xi` held:
the stored force shrinks with the contact), the simplified Mindlin-Deresiewicz treatment used in DEM
codes for oblique impacts. The reason is energy: the elastic energy of the spring is
`U_t = |F_t|^2 / (2 k_t)`; the purely incremental law creates energy on unloading
(`dU_t/dt = -F_t . V_tau + |F_t|^2 |dk_t/dt| / (2 k_t^2)` there), the total law `F_t = -k_t xi` creates it
on loading, and this combination never does (both extra terms are `<= 0`). At the maximum approach
the force is carried over unchanged (`xi = -F_t / k_t` with the unloading `k_t`, stiffer by
`1 / eta*^2`, so `U_t` drops there: dissipation, never creation). With a constant `k_t` (the linear
spring within a branch) the three laws coincide.

**Initial stick or slip.** At first touch both `F_t` and `mu F_n` vanish; their ratio is
`kappa |V_tau-| / (mu |V_n-|)` to leading order for both laws of force: the contact starts in stick
where that ratio is below 1, in slip otherwise.

**Scaling: what the outcome depends on.** With the velocity scale `U = |V_n-|`, the impulse scale
`P = (m + 1) U / (2 C_nn)`, the approach scale `delta* = ((m + 1) U^2 / (2 k C_nn))^(1/(m + 1))` (the
maximum approach of the frictionless elastic normal impact) and the time scale `delta* / U`, the
equations become

    di/ds = (f_t, f_n),  v = v- + c i,  c = (m + 1) C / (2 C_nn),  f_n = d^m (loading),
    k_t / k = kappa m d^(m - 1),  v_n- = -1,

free of `k` (Young's modulus, the radius) and of the speed. So `I / P` and `V+ / U` depend only on the
shape of the force law (`m`), the stiffness ratio `kappa`, `mu`, `eta*`, the mass distribution
`C / C_nn` and the direction of `V-` (`V_tau- / |V_n-|`: the angle of incidence and the spin). This
is exact, for every `eta*` of this model, not only the elastic one; the solve works in these units.

**Integration.** Each phase (loading or unloading, stick or slip) is one smooth diffrax solve, ending
at the first of two events (its stick/slip transition, or the end of loading / the separation); the
phases are chained by `lax.scan` over at most `max_phases` phases. No vector field has a sign or norm
switch in it. The first phase starts at `s0 = 1e-5` (in units of the time scale) from the leading-order
state there (relative error `O(s0)` on an impulse of `O(s0^(m+1))`), because at `s = 0` the stick/slip
conditions are `0 / 0`. Each event's state is re-stepped from the start of its last step and moved
onto the condition's root by one Newton step (`_polish`, as the rigid slip phase does). In a 3-D slip
phase the spring's direction relaxes towards the sliding direction over the length `mu F_n / k_t`,
which is floored at `1e-6 delta*` (the only departure from the equations above; it acts only where the
force is ~1e-9 of its peak, and moves the impulse by far less than rtol).

**Accuracy** (float64, default `rtol = 1e-10`): the impulse agrees with an independent scipy DOP853
integration of the same equations in dimensional units at rtol 1e-12 to 4.6e-10 relative, planar and
3-D (`tests/test_compliance.py`). Gradients converge more slowly than values (`k_t ~ sqrt(delta)` has
an infinite derivative at first touch and at the separation): about 1e-5 relative at the default rtol.
"""

from __future__ import annotations

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from ._compliance_laws import (
    COMPLIANCE_NAMES as COMPLIANCE_NAMES,
    AbstractCompliance as AbstractCompliance,
    HertzMindlin as HertzMindlin,
    LinearSpring as LinearSpring,
    _as_float,
    compliance_from_name as compliance_from_name,
    mindlin_ratio as mindlin_ratio,
)
from ._observables import (
    SphereRebound,
    check_sphere_inputs,
    rebound_observables,
    sphere_approach,
    sphere_domain,
    sphere_inputs,
)
from ._restitution import RULE_KINDS, AbstractRule, RuleSpec, Stronge, _is_concrete
from ._safe_math import safe_div, safe_norm, safe_sqrt
from ._slip_ode import _KeepStepStart, _steppable, polish_event
from ._solution import enumeration_names

# --------------------------------------------------------------------------------------------------
# Result


class CompliantStatus(eqx.Enumeration):
    """Outcome codes of [`jaximpact.solve_compliant`][]."""

    successful = "the compliant collision was solved"
    no_impact = "separating or resting contact (V_n- >= 0): no impact; zero impulse"
    invalid_input = (
        "an input is invalid: NaN or infinite values, C not symmetric positive definite, mu < 0, "
        "eta* outside (0, 1] or a negative stiffness ratio"
    )
    max_phases_reached = (
        "more stick/slip phases than max_phases: raise max_phases (a tangential oscillation with "
        "many transitions)"
    )
    max_steps_reached = "a phase's integration reached max_steps: raise max_steps or loosen rtol"
    solver_failed = "a phase's integration failed (diffrax reported an error)"


COMPLIANT_STATUS_NAMES: tuple[str, ...] = enumeration_names(CompliantStatus)
"""The names of [`jaximpact.CompliantStatus`][], indexed by status code."""


class CompliantSolution(eqx.Module):
    """The result of [`jaximpact.solve_compliant`][] (a batch under `jax.vmap`), in the contact frame.

    **Fields:**

    - `impulse`: the total impulse `I` on body 1; `v_plus`: `V+ = V- + C I`.
    - `energy_change`: `Delta T = 0.5 (V- + V+, I)` (Kelvin, 2.5).
    - `p_compression`: the normal impulse at the maximum approach.
    - `duration`: the contact time in units of `delta* / |V_n-|` (module docstring; `~3.22` for a
      frictionless elastic Hertz impact, `pi` for the linear spring).
    - `stuck`: whether the contact stuck at some time (a stick phase occurred); `start_stick`:
      whether it started in stick (`kappa |V_tau-| < mu |V_n-|`).
    - `num_transitions`: the number of stick/slip transitions; `num_phases`: the number of phases.
    - `num_steps`: solver steps, all phases; `status`: a [`jaximpact.CompliantStatus`][].
    """

    impulse: Float[Array, "*batch dim"]
    v_plus: Float[Array, "*batch dim"]
    energy_change: Float[Array, "*batch"]
    p_compression: Float[Array, "*batch"]
    duration: Float[Array, "*batch"]
    stuck: Bool[Array, "*batch"]
    start_stick: Bool[Array, "*batch"]
    num_transitions: Int[Array, "*batch"]
    num_phases: Int[Array, "*batch"]
    num_steps: Int[Array, "*batch"]
    status: CompliantStatus


# --------------------------------------------------------------------------------------------------
# The dimensionless phases
#
# State y = (i [dim], d, q [tan]); q is the tangential spring in the phase's own variable:
#   phase 0, loading stick:   q = f_t (incremental law)
#   phase 1, loading slip:    q = e, the unit direction of f_t = mu f_n e
#   phase 2, unloading stick: q = x, the elongation (scaled law f_t = -k_t x)
#   phase 3, unloading slip:  q = e
# Every condition is negative inside its phase and rises through 0 at its event.

LOAD_STICK, LOAD_SLIP, UNLOAD_STICK, UNLOAD_SLIP = 0, 1, 2, 3
_S0 = 1e-5  # the start of the first phase (module docstring)
_TAU_MIN = 1e-6  # the shortest relaxation length of the slip direction, in delta* (`_vector_field`)
_S_MAX = 1e3  # a phase cannot last this long (the whole contact lasts about pi)


def _pow(u, m):
    """`u^m` for `u >= 0` and the exponents that occur (`m` and `m - 1`, `m` = 3/2 or 1, an array:
    Hertz and the linear spring share one compiled solve), with a finite derivative at `u = 0` (a
    plain `u ** 0.5` has an infinite one there: NaN gradients where the contact closes)."""
    u = jnp.maximum(u, 0.0)
    r = safe_sqrt(u)
    return jnp.select([m == 0.0, m == 0.5, m == 1.0], [jnp.ones_like(u), r, u], u * r)


def _fn(d, unload, p):
    """The normal force and the tangential stiffness `k_t = kappa dF_n/dd` of the current branch."""
    m = p["m"]
    # the branch: F_n = scale (d - offset)^m, (1, 0) loading, (eta^(-2m), d_p) unloading
    scale = jnp.where(unload, p["eta"] ** (-2.0 * m), 1.0)
    u = d - jnp.where(unload, p["dp"], 0.0)
    fn = scale * _pow(u, m)
    kt = p["kappa"] * m * scale * _pow(u, m - 1.0)
    return fn, kt


def _unit(q):
    n = safe_norm(q)
    return safe_div(q, n, n > 0, 0.0)


def _perpendicular(vt, e):
    """`(1 - e e^T) v_t`, exactly 0 where `v_t` is along `e` (a planar motion in a 3-D frame): as
    `n (n . v_t)`, `n` the in-plane normal of `e` (`v_t - e (e . v_t)` leaves rounding noise that the
    relaxation rate, up to `1 / _TAU_MIN`, would amplify into the step-size control)."""
    if vt.shape[0] == 1:
        return jnp.zeros_like(vt)
    n = jnp.stack([-e[1], e[0]])
    return n * jnp.dot(n, vt)


def _tangential_force(y, ph, p):
    D = p["dim"]
    d = y[D]
    q = y[D + 1 :]
    unload = ph >= UNLOAD_STICK
    fn, kt = _fn(d, unload, p)
    slip = (ph == LOAD_SLIP) | (ph == UNLOAD_SLIP)
    ft = jnp.where(slip, p["mu"] * fn * _unit(q), jnp.where(unload, -kt * q, q))
    return ft, fn, kt


def _vector_field(s, y, args):
    p = args
    D = p["dim"]
    ph = p["phase"]
    i = y[:D]
    v = p["v"] + p["c"] @ i
    vt = v[:-1]
    ft, fn, kt = _tangential_force(y, ph, p)
    e = _unit(y[D + 1 :])
    # slip: the direction follows the sliding velocity, mu f_n de/ds = -k_t (1 - e e^T) v_t
    # (identically 0 in a planar contact). Where the contact closes or opens mu f_n / k_t -> 0 and
    # the relaxation of e towards -v_t/|v_t| becomes infinitely fast: an explicit solver then never
    # reaches the separation (its steps shrink with d - d_p). The relaxation time is floored at
    # _TAU_MIN; that changes e only where mu f_n / k_t < _TAU_MIN, where the force is ~1e-9 of
    # its peak and e is already within ~_TAU_MIN of -v_t/|v_t|: far below rtol on the impulse.
    # (and past the separation, where a step that brackets it lands, the same limit 1 / _TAU_MIN:
    # a vector field that jumped there would make the step controller reject the bracketing step)
    den = p["mu"] * fn + _TAU_MIN * kt
    rate = safe_div(kt, den, den > 0, 1.0 / _TAU_MIN)
    de = -rate * _perpendicular(vt, e)
    dq = jnp.select([ph == LOAD_STICK, ph == UNLOAD_STICK], [-kt * vt, vt], de)
    return jnp.concatenate([ft, fn[None], -v[-1:], dq])


def _conditions(y, p):
    """(transition, end) conditions of the phase `p["phase"]`."""
    D = p["dim"]
    ph = p["phase"]
    m = p["m"]
    mu = p["mu"]
    kappa = p["kappa"]
    v = p["v"] + p["c"] @ y[:D]
    vt, vn = v[:-1], v[-1]
    d = y[D]
    ft, fn, kt = _tangential_force(y, ph, p)
    e = _unit(y[D + 1 :])
    # loading stick -> slip: |f_t| reaches mu f_n (in ratio form: both vanish at first touch)
    c0 = safe_div(safe_norm(ft), fn, fn > 0, 0.0) - mu
    # loading slip -> stick: the slip rate lambda (times -kappa) rises through 0; with
    # mu f_n / k_t = mu d / (kappa m) the rate is -kappa lambda = kappa v_t . e - mu v_n
    c1 = kappa * jnp.dot(vt, e) - mu * vn
    # unloading stick -> slip: the scaled spring's force reaches the limit
    c2 = safe_norm(ft) - mu * fn
    # unloading slip -> stick: on the unloading branch mu f_n / k_t = mu (d - d_p) / (kappa m), so
    # -kappa lambda = kappa v_t . e - mu v_n / m (the stored force also shrinks with k_t: the 1/m)
    c3 = kappa * jnp.dot(vt, e) - mu * vn / m
    trans = jnp.select([ph == LOAD_STICK, ph == LOAD_SLIP, ph == UNLOAD_STICK], [c0, c1, c2], c3)
    # without friction the contact never sticks (and would chatter at V_tau = 0)
    trans = jnp.where(((ph == LOAD_SLIP) | (ph == UNLOAD_SLIP)) & (mu <= 0), -1.0, trans)
    end = jnp.where(ph >= UNLOAD_STICK, p["dp"] - d, vn)
    return trans, end


def _first_of(t, y, args, **kwargs):
    """Both conditions rise through 0 at their event; their maximum rises at the first of the two,
    so one scalar condition, located by bisection (which cannot leave its bracket), serves both."""
    trans, end = _conditions(y, args)
    # diffrax pads with a Python float (float64 under x64): keep the default float dtype
    return jnp.maximum(trans, end).astype(jnp.result_type(float))


def _map_state(y, old, new, p):
    """The spring's variable carried across a transition (`q` per phase, above): the force is
    continuous; a stick phase entered from slip holds exactly the limit force."""
    D = p["dim"]
    ft, _, _ = _tangential_force(y, old, dict(p, phase=old))
    _, kt = _fn(y[D], new >= UNLOAD_STICK, p)
    e = _unit(ft)
    # a slip phase entered with no stored force (mu = 0): along -V_tau
    v = p["v"] + p["c"] @ y[:D]
    e = jnp.where(safe_norm(e) > 0, e, -_unit(v[:-1]))
    x = -safe_div(ft, kt, kt > 0, 0.0)
    q = jnp.select([new == LOAD_STICK, new == UNLOAD_STICK], [ft, x], e)
    return jnp.concatenate([y[: D + 1], q])


class _Options(eqx.Module):
    solver: dfx.AbstractAdaptiveSolver
    rtol: Array
    atol: Array
    max_steps: int = eqx.field(static=True)
    max_phases: int = eqx.field(static=True)
    adjoint: dfx.AbstractAdjoint


def _phase(y0, s0, ph, active, p, opts: _Options):
    """One phase: a smooth solve from `s0` to its first event (zero-length when inactive)."""
    dtype = y0.dtype
    pp = dict(p, phase=ph)
    eps = jnp.finfo(dtype).eps
    root_tol = jnp.maximum(opts.rtol * 1e-2, 16 * eps)
    # root tolerances follow rtol, an array: Bisection is annotated with floats
    event = dfx.Event(
        _first_of,
        root_finder=optx.Bisection(rtol=root_tol, atol=root_tol, flip=False),  # pyright: ignore
        direction=True,
    )
    # each phase runs in its own time from 0 (the field is autonomous): the step times are then
    # independent of the parameters, as `_polish` needs (it holds the last step's start fixed)
    t1 = jnp.where(active, _S_MAX, 0.0).astype(dtype)
    controller = dfx.PIDController(rtol=opts.rtol, atol=opts.atol)  # pyright: ignore
    term = dfx.ODETerm(_vector_field)
    sol = dfx.diffeqsolve(
        term,
        _KeepStepStart(opts.solver),
        t0=jnp.zeros((), dtype),
        t1=t1,
        dt0=None,
        y0=y0,
        args=pp,
        saveat=dfx.SaveAt(t1=True, solver_state=True),
        stepsize_controller=controller,
        event=event,
        max_steps=opts.max_steps,
        adjoint=opts.adjoint,
        throw=False,
    )
    fired = active & sol.event_mask  # pyright: ignore
    ran = fired & (sol.stats["num_steps"] > 0)  # pyright: ignore
    y, tau = _polish(term, _steppable(opts.solver), sol, pp, ran)
    s = s0 + tau
    trans, end = _conditions(y, pp)
    is_end = fired & (end >= trans)
    is_trans = fired & ~is_end
    res = sol.result
    # an active phase that reached no event ran out of steps (or time): a failure
    failed = jnp.where(
        ~active | fired,
        0,
        jnp.where(res == dfx.RESULTS.max_steps_reached, 2, 3),
    )
    steps = jnp.asarray(sol.stats["num_steps"], jnp.int32)  # pyright: ignore
    return y, s, is_end, is_trans, jnp.asarray(failed, jnp.int32), steps


def _polish(term, solver, sol, args, ran):
    # As the rigid slip phase does: read from the dense output the state at an event was 10-50 rtol
    # off (measured, the Hertz and linear laws against scipy), re-stepped and moved onto the root
    # about rtol.
    return polish_event(term, solver, sol, args, ran, _vector_field, _first_of)


def _solve_scaled(c, v, mu, kappa, eta, m, opts: _Options):
    """The dimensionless problem (`v_n- = -1`, `c_nn = (m + 1) / 2`): the impulse `i`, the normal
    impulse at maximum approach, the duration, the stick/slip record and the failure code."""
    dtype = c.dtype
    D = c.shape[0]
    vt = v[:-1]
    p = dict(c=c, v=v, mu=mu, kappa=kappa, eta=eta, m=m, dim=D, dp=jnp.zeros((), dtype))
    # First touch: stick where kappa |v_t| < mu |v_n| (module docstring), and the leading-order state
    # at s0: d = s0, f_n = s0^m, f_t = -kappa s0^m v_t (stick) or mu s0^m e, e = -v_t / |v_t| (slip).
    s0 = jnp.asarray(_S0, dtype)
    stick0 = kappa * safe_norm(vt) < mu
    fn0 = _pow(s0, m)
    e0 = -_unit(vt)
    q0 = jnp.where(stick0, -kappa * fn0 * vt, e0)
    ft0 = jnp.where(stick0, q0, mu * fn0 * e0)
    i0 = jnp.concatenate([ft0, fn0[None]]) * s0 / (m + 1.0)
    y0 = jnp.concatenate([i0, s0[None], q0])
    ph0 = jnp.where(stick0, LOAD_STICK, LOAD_SLIP).astype(jnp.int32)

    def body(carry, _):
        y, s, ph, dp, done, count, p1, failed, steps, stuck = carry
        active = ~done & (failed == 0)
        yn, sn, is_end, is_trans, f, st = _phase(y, s, ph, active, dict(p, dp=dp), opts)
        unload = ph >= UNLOAD_STICK
        # the end of loading: the residual approach of Stronge's hysteresis, and the unloading phase
        compress_end = is_end & ~unload
        dmax = yn[D]
        dp_new = jnp.where(compress_end, (1.0 - eta * eta) * dmax, dp)
        slip = (ph == LOAD_SLIP) | (ph == UNLOAD_SLIP)
        ph_trans = jnp.where(slip, ph - 1, ph + 1)
        ph_new = jnp.where(is_trans, ph_trans, jnp.where(compress_end, ph + 2, ph))
        pm = dict(p, dp=dp_new)
        y_new = jnp.where(is_trans | compress_end, _map_state(yn, ph, ph_new, pm), yn)
        done_new = done | (is_end & unload)
        p1 = jnp.where(compress_end, yn[D - 1], p1)
        stuck = stuck | (is_trans & slip)
        carry = (
            jnp.where(active, y_new, y),
            jnp.where(active, sn, s),
            jnp.where(active, ph_new, ph).astype(jnp.int32),
            jnp.where(active, dp_new, dp),
            done_new,
            count + is_trans.astype(jnp.int32),
            p1,
            jnp.where(active, f, failed),
            steps + st,
            stuck,
        )
        return carry, None

    z = jnp.zeros((), dtype)
    zi = jnp.zeros((), jnp.int32)
    init = (y0, s0, ph0, z, jnp.asarray(False), zi, z, zi, zi, stick0)
    (y, s, ph, dp, done, count, p1, failed, steps, stuck), _ = jax.lax.scan(
        body, init, None, length=opts.max_phases
    )
    failed = jnp.where((failed == 0) & ~done, 1, failed)
    return y[:D], p1, s, stick0, stuck, count, failed, steps


# --------------------------------------------------------------------------------------------------
# Public entry points


def _coefficient_of(rule) -> Array:
    """`eta*` from a Stronge rule; every other rule is refused (it has no meaning here)."""
    if isinstance(rule, Stronge):
        return rule.coefficient
    if isinstance(rule, RuleSpec):
        if _is_concrete(rule.kind) and np.any(np.asarray(rule.kind) != RULE_KINDS["stronge"]):
            raise ValueError(_refusal("a RuleSpec of another kind"))
        return rule.k
    if isinstance(rule, AbstractRule):
        raise ValueError(_refusal(f"{type(rule).__name__} ({rule.describe()})"))
    raise TypeError(f"rule must be jaximpact.Stronge(eta); got {type(rule).__name__}")


def _refusal(what: str) -> str:
    return (
        f"a compliant contact takes only Stronge's energetic coefficient, not {what}: the normal "
        "force's hysteresis is what dissipates, and only its work ratio (Stronge's eta*^2) is a "
        "property of the contact; Newton's e, Poisson's kappa and Ivanov's eta are outcomes of the "
        "compliant solve (read them from v_plus and the impulse), not inputs. Pass "
        "rule=jaximpact.Stronge(eta) with eta in (0, 1] (1 is elastic)."
    )


def default_compliant_tolerances(dtype) -> dict[str, float]:
    """`rtol`, `atol` of the compliant solve: `1e-10`, `1e-12` in float64; `1e-6`, `1e-8` in float32."""
    if jnp.dtype(dtype) == jnp.float64:
        return dict(rtol=1e-10, atol=1e-12)
    return dict(rtol=1e-6, atol=1e-8)


def solve_compliant(
    C: Float[ArrayLike, "dim dim"],
    v_minus: Float[ArrayLike, " dim"],
    *,
    mu: Float[ArrayLike, ""] | float,
    compliance: AbstractCompliance,
    rule: Stronge | RuleSpec | AbstractRule,
    rtol: Float[ArrayLike, ""] | None = None,
    atol: Float[ArrayLike, ""] | None = None,
    solver: dfx.AbstractAdaptiveSolver | None = None,
    max_steps: int = 4096,
    max_phases: int = 8,
    adjoint: dfx.AbstractAdjoint | None = None,
    throw: bool = True,
) -> CompliantSolution:
    """Solve one collision of a compliant contact with Coulomb friction in time (module docstring).

    Same conventions as [`jaximpact.solve`][]: `C` the inverse effective mass in the contact frame
    `(t1, t2, n)` (or `(t, n)`), `V = V- + C I`, `V_n- < 0` approaching. Jittable, vmappable over every
    array argument (and the compliance's and rule's leaves), differentiable in reverse mode (and in
    forward mode with `adjoint=diffrax.ForwardMode()`).

    **Arguments:**

    - `C`, `v_minus`, `mu`: as for [`jaximpact.solve`][].
    - `compliance`: a [`jaximpact.HertzMindlin`][] or [`jaximpact.LinearSpring`][].
    - `rule`: `jaximpact.Stronge(eta)`, `eta` in `(0, 1]`; the other rules are refused.
    - `rtol`, `atol`: the integration tolerances (dimensionless; default
      [`jaximpact.default_compliant_tolerances`][]); `solver`: diffrax solver (default Dopri5); `max_steps` per phase; `max_phases`: the most stick/slip/loading
      phases (static: the length of the scan); `adjoint`: diffrax adjoint (default
      `RecursiveCheckpointAdjoint`).
    - `throw`: raise on invalid inputs and failed solves (`False`: report them in `status`).

    **Returns:** a [`jaximpact.CompliantSolution`][].
    """
    if not isinstance(compliance, AbstractCompliance):
        raise TypeError(
            "compliance must be a jaximpact.HertzMindlin or jaximpact.LinearSpring; got "
            f"{type(compliance).__name__}"
        )
    return _solve_arrays(
        C,
        v_minus,
        mu,
        compliance.stiffness_ratio,
        compliance.exponent,
        _coefficient_of(rule),
        rtol=rtol,
        atol=atol,
        solver=solver,
        max_steps=max_steps,
        max_phases=max_phases,
        adjoint=adjoint,
        throw=throw,
    )


def _solve_arrays(
    C,
    v_minus,
    mu,
    kappa,
    exponent,
    eta,
    *,
    rtol,
    atol,
    solver,
    max_steps,
    max_phases,
    adjoint,
    throw,
) -> CompliantSolution:
    """`solve_compliant` on arrays: the law as its stiffness ratio and exponent (an array: 1 or 3/2),
    so that one compiled solve serves both laws."""
    C = jnp.asarray(C)
    v = jnp.asarray(v_minus)
    dtype = jnp.result_type(C, v, jnp.asarray(mu))
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    C = C.astype(dtype)
    v = v.astype(dtype)
    mu = jnp.asarray(mu, dtype)
    eta = jnp.asarray(eta, dtype)
    kappa = jnp.asarray(kappa, dtype)
    m = jnp.asarray(exponent, dtype)
    if C.ndim != 2 or C.shape[0] != C.shape[1] or C.shape[0] not in (2, 3):
        raise ValueError(f"C must have shape (3, 3) or (2, 2); got {C.shape}")
    if v.shape != (C.shape[0],):
        raise ValueError(f"v_minus must have shape ({C.shape[0]},); got {v.shape}")
    for name, x in (("mu", mu), ("eta*", eta), ("stiffness ratio", kappa)):
        if jnp.ndim(x) != 0:
            raise ValueError(f"{name} must be a scalar (use jax.vmap for batches); got {x.shape}")
    tols = default_compliant_tolerances(dtype)
    opts = _Options(
        # Dopri5 in both dtypes: against Dopri8 at rtol 1e-10 it takes 2-3x the steps, but compiles
        # in half the time and ran 1e4 vmapped sphere rebounds 1.6x faster (5.6e3/s against 3.6e3/s;
        # Tsit5 4.0e3/s), at the same accuracy against scipy (4.6e-10 relative at most: the Hertz
        # force's d^(3/2) at first touch and at the separation limits every order)
        solver=dfx.Dopri5() if solver is None else solver,
        rtol=jnp.asarray(tols["rtol"] if rtol is None else rtol, dtype),
        atol=jnp.asarray(tols["atol"] if atol is None else atol, dtype),
        max_steps=max_steps,
        max_phases=max_phases,
        adjoint=dfx.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
    )

    Cs = 0.5 * (C + C.T)
    det = jnp.linalg.det(Cs)
    minor = Cs[0, 0] if C.shape[0] == 2 else Cs[0, 0] * Cs[1, 1] - Cs[0, 1] ** 2
    finite = jnp.all(jnp.isfinite(C)) & jnp.all(jnp.isfinite(v))
    finite = finite & jnp.isfinite(mu) & jnp.isfinite(eta) & jnp.isfinite(kappa)
    sym = jnp.max(jnp.abs(C - C.T)) <= jnp.sqrt(jnp.finfo(dtype).eps) * jnp.max(jnp.abs(C))
    valid = finite & sym & (Cs[0, 0] > 0) & (minor > 0) & (det > 0)
    valid = valid & (mu >= 0) & (eta > 0) & (eta <= 1) & (kappa >= 0)
    if throw and _is_concrete(valid) and not bool(np.asarray(valid)):
        raise ValueError(
            "jaximpact.solve_compliant: "
            + CompliantStatus[CompliantStatus.invalid_input]
            + f" (mu={np.asarray(mu)}, eta*={np.asarray(eta)}, kappa={np.asarray(kappa)})"
        )
    impact = v[-1] < 0
    go = valid & impact

    # the scaling (module docstring); rows that do not go get harmless stand-ins
    Cnn = jnp.where(go, Cs[-1, -1], 1.0)
    U = jnp.where(go, -v[-1], 1.0)
    c = jnp.where(go, 0.5 * (m + 1.0) * Cs / Cnn, jnp.eye(C.shape[0], dtype=dtype) * 0.5 * (m + 1))
    vs = jnp.where(go, v / U, -jnp.eye(C.shape[0], dtype=dtype)[-1])
    mu_s = jnp.where(go, mu, 0.0)
    eta_s = jnp.where(go, eta, 1.0)
    kappa_s = jnp.where(go, kappa, 1.0)
    i, p1, s, start_stick, stuck, count, failed, steps = _solve_scaled(
        c, vs, mu_s, kappa_s, eta_s, m, opts
    )
    P = 0.5 * (m + 1.0) * U / Cnn
    impulse = jnp.where(go, P * i, 0.0)
    v_plus = v + C @ impulse
    dT = 0.5 * jnp.dot(v + v_plus, impulse)
    code = jnp.where(
        ~valid,
        CompliantStatus.invalid_input._value,  # pyright: ignore
        jnp.where(
            ~impact,
            CompliantStatus.no_impact._value,  # pyright: ignore
            jnp.select(
                [failed == 1, failed == 2, failed == 3],
                [
                    CompliantStatus.max_phases_reached._value,  # pyright: ignore
                    CompliantStatus.max_steps_reached._value,  # pyright: ignore
                    CompliantStatus.solver_failed._value,  # pyright: ignore
                ],
                CompliantStatus.successful._value,  # pyright: ignore
            ),
        ),
    )
    code = jnp.asarray(code, jnp.asarray(CompliantStatus.successful._value).dtype)  # pyright: ignore
    status = eqx.tree_at(lambda st: st._value, CompliantStatus.successful, code)  # pyright: ignore
    if throw:
        bad = go & (failed > 0)
        impulse = eqx.error_if(
            impulse,
            bad,
            "jaximpact.solve_compliant: the solve failed (see status with throw=False)",
        )
    return CompliantSolution(
        impulse=impulse,
        v_plus=v_plus,
        energy_change=dT,
        p_compression=jnp.where(go, P * p1, 0.0),
        duration=jnp.where(go, s, 0.0),
        stuck=go & stuck,
        start_stick=go & start_stick,
        num_transitions=jnp.where(go, count, 0),
        num_phases=jnp.where(go, count + 2, 0),
        num_steps=steps,
        status=status,
    )


def compliant_sphere_rebound(
    angle_deg: Float[ArrayLike, ""],
    speed_m_s: Float[ArrayLike, ""],
    *,
    mu: Float[ArrayLike, ""] | float,
    compliance: AbstractCompliance,
    rule: Stronge | RuleSpec | AbstractRule,
    radius: float | Float[ArrayLike, ""],
    mass: float | Float[ArrayLike, ""],
    inertia: float | Float[ArrayLike, ""] | None = None,
    spin: Float[ArrayLike, ""] | Float[ArrayLike, "3"] | None = None,
    **solve_options,
) -> SphereRebound:
    """Rebound of a sphere from a fixed plane with a compliant contact: the observables of
    [`jaximpact.sphere_rebound`][] (same geometry, same definitions), from
    [`jaximpact.solve_compliant`][]. The `solution` field holds the
    [`jaximpact.CompliantSolution`][].

    **Arguments:** as for [`jaximpact.sphere_rebound`][], plus `compliance` (and `rule`, a
    `Stronge`); `solve_options` go to [`jaximpact.solve_compliant`][].

    Rows are reported as [`jaximpact.sphere_rebound`][] reports them: outside the sphere's domain
    (an angle outside `[0, 90]`, a negative speed, a body that is not > 0) `invalid_input` with NaN
    values (a `ValueError` with `throw=True`); without an impact (90 degrees, speed 0) `no_impact`
    with NaN observables and the velocity and spin unchanged.
    """
    where = "jaximpact.compliant_sphere_rebound"
    check_sphere_inputs(
        where, angle_deg=angle_deg, speed_m_s=speed_m_s, radius=radius, mass=mass,
        inertia=inertia, spin=spin,
    )  # fmt: skip
    planar = spin is None or jnp.ndim(spin) == 0
    angle_deg, speed_m_s, mass, radius = (
        _as_float(x) for x in (angle_deg, speed_m_s, mass, radius)
    )
    throw = solve_options.get("throw", True)
    angle_deg, outside = sphere_domain(
        where, angle_deg, speed_m_s, mass, radius, inertia, spin, False, throw
    )
    a, speed, m, R, J, w = sphere_inputs(angle_deg, speed_m_s, mass, radius, inertia, spin)
    dtype = a.dtype
    z = jnp.zeros((), dtype)
    v = jnp.stack(sphere_approach(angle_deg, speed, a))
    # outside the domain: solved as invalid (NaN, so `invalid_input`), as the rigid rebound does
    v_in = jnp.where(outside, jnp.nan, v)
    V = v_in + jnp.stack([-R * w[1], R * w[0], z])  # w x r, r = (0, 0, -R)
    k_t = 1.0 / m + R * R / J
    if planar:
        C = jnp.diag(jnp.stack([k_t, 1.0 / m]))
        sol = solve_compliant(
            C, jnp.stack([V[0], V[2]]), mu=mu, compliance=compliance, rule=rule, **solve_options
        )
        I = jnp.stack([sol.impulse[0], z, sol.impulse[1]])
    else:
        C = jnp.diag(jnp.stack([k_t, k_t, 1.0 / m]))
        sol = solve_compliant(C, V, mu=mu, compliance=compliance, rule=rule, **solve_options)
        I = sol.impulse
    obs, v_plus, w_plus = rebound_observables(v_in, w, I, sol.energy_change, m, R, J)
    # as the rigid rebound: a row without an impact, or outside the domain, measures nothing
    unmeasured = (V[2] >= 0) | outside
    return SphereRebound(
        **{k: jnp.where(unmeasured, jnp.nan, x) for k, x in obs.items()},
        velocity=v_plus,
        spin=w_plus,
        solution=sol,  # pyright: ignore[reportArgumentType]
    )
