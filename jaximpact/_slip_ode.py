"""The 3-D slip phase whose direction turns, integrated with diffrax.

While `V_tau != 0` the impulse obeys `dI/dp = n - mu theta`, `theta = V_tau / |V_tau|` (1.3), and the
slip direction turns at the rate `d theta / dp ~ 1 / |V_tau|` (2.8): singular at stick. We integrate
instead in the regularised variable `s` with `dp / ds = |V_tau|` (docs/PAPER_NOTES.md, trap 1):

    dI/ds = n |V_tau| - mu V_tau,      V = V- + C I (2.3),
    dW/ds = V_n |V_tau|,               dE/ds = (V_n - mu |V_tau|) |V_tau| = Z |V_tau|.

This vector field holds no `1 / |V_tau|` and is smooth while `V_tau != 0`: near stick `|V_tau|` decays
exponentially in `s` at the finite rate `-(b, theta)`, so the integrator neither chatters nor steps past
the stick point (in `s` the path only approaches it). The solve stops where `|V_tau|` falls to
`stick_tol * |V-|` and the last sliver is closed analytically along the current direction; the error of
that closure is `O(stick_tol * |V-|)` times the remaining turn of `theta`, which itself decays there.

The state is made dimensionless by `|V-|` and `tr(C) / dim`, so tolerances are relative to the data's
own scale (docs/PAPER_NOTES.md, trap 11). Each milestone is a separate smooth solve with two events (the milestone's
own condition, then stick), so no sign or norm discontinuity is ever inside a vector field (diffrax
issue 729) and two conditions of one solve never race (diffrax issue 639: the milestone is first in
pytree order, and a stick that a milestone's step overtook is seen at the next start).

Each event is located by bisection on the last step's dense output, but the state there is re-stepped
from the start of that step and moved onto the condition's root by one Newton step (`_polish`):
Dopri8's dense output is accurate to only 10-140 x rtol, its steps to about rtol.

Milestones, in order: `I1` (`V_n = 0`), `I0` (`Z = 0`), and the rule's end from the latest milestone
before it. What the slip phase does not reach (it stuck first) is located on the following linear phase
by `_closed_form`.
"""

from typing import NamedTuple

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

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
from ._safe_math import matvec, safe_div, safe_norm, safe_sqrt


class OdeOptions(eqx.Module):
    """Accuracy options of the slip-phase integration (see [`jaximpact.solve`][])."""

    solver: dfx.AbstractAdaptiveSolver
    rtol: Float[Array, ""] | float
    atol: Float[Array, ""] | float
    max_steps: int = eqx.field(static=True)
    stick_tol: Float[Array, ""] | float
    # None: the caller differentiates the slip phase itself, by forward mode
    # (`_solve._integrate_gathered`); the solves then run with diffrax's `ForwardMode`
    adjoint: dfx.AbstractAdjoint | None


class _KeepStepStart(dfx.AbstractAdaptiveSolver, dfx.AbstractWrappedSolver):
    """`solver`, also keeping the start `(t, y, solver state)` of the last accepted step in its state,
    so that a milestone found on the last step's dense output can be re-stepped to exactly (see
    `_polish`). The dense output of Dopri8 has per-step error O(h^6) where its steps have O(h^9):
    the state read from it at an event is off by 10-140 x rtol, the re-stepped state is not."""

    # diffrax's own wrappers (`HalfSolver`) declare these the same way; pyright reads the base's
    # abstract and class variables as incompatible with a field and properties
    solver: dfx.AbstractAdaptiveSolver  # pyright: ignore[reportIncompatibleVariableOverride]

    @property
    def term_structure(self):  # pyright: ignore[reportIncompatibleVariableOverride]
        return self.solver.term_structure

    @property
    def interpolation_cls(self):  # pyright: ignore
        return self.solver.interpolation_cls

    @property
    def term_compatible_contr_kwargs(self):  # pyright: ignore[reportIncompatibleVariableOverride]
        return self.solver.term_compatible_contr_kwargs

    def order(self, terms):
        return self.solver.order(terms)

    def strong_order(self, terms):
        return self.solver.strong_order(terms)

    def error_order(self, terms):
        return self.solver.error_order(terms)

    def init(self, terms, t0, t1, y0, args):
        state = self.solver.init(terms, t0, t1, y0, args)
        return state, t0, y0, state

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        state = solver_state[0]
        y1, err, dense, new_state, result = self.solver.step(
            terms, t0, t1, y0, args, state, made_jump
        )
        return y1, err, dense, (new_state, t0, y0, state), result

    def func(self, terms, t0, y0, args):
        return self.solver.func(terms, t0, y0, args)

    # `diffeqsolve` reads (and sets) these on the solver it is given: `isinstance` checks of a wrapped
    # solver are forwarded to the wrapped one, so an implicit or Runge-Kutta `solver` is asked for them.
    @property
    def root_finder(self):
        return self.solver.root_finder  # pyright: ignore

    @property
    def scan_kind(self):
        return self.solver.scan_kind  # pyright: ignore


def _steppable(solver):
    """`solver` ready to step outside `diffeqsolve`. A Runge-Kutta solver's stages default to a
    checkpointed loop, a `custom_vjp` that forward mode (`jax.jvp`, `jacfwd`) cannot go through, and
    a plain `lax` loop has no reverse mode; `diffeqsolve` picks one per adjoint, and for one step
    outside it the bounded loop serves both modes."""
    if isinstance(solver, dfx.AbstractRungeKutta) and solver.scan_kind is None:
        return eqx.tree_at(lambda s: s.scan_kind, solver, "bounded", is_leaf=lambda x: x is None)
    return solver


def _with_controller_tols(solver, controller: dfx.PIDController):
    """What `diffeqsolve` does to an implicit solver whose root finder takes the step-size controller's
    tolerances (`diffrax.with_stepsize_controller_tols`), done here because `_polish` steps the
    solver outside `diffeqsolve`."""
    if not isinstance(solver, dfx.AbstractImplicitSolver):
        return solver
    values = {"rtol": controller.rtol, "atol": controller.atol, "norm": controller.norm}
    names = [
        k for k in values if type(getattr(solver.root_finder, k)).__name__ == "_UseStepSizeTol"
    ]
    return eqx.tree_at(
        lambda s: tuple(getattr(s.root_finder, k) for k in names),
        solver,
        tuple(values[k] for k in names),
    )


class StageResult(NamedTuple):
    y: Float[Array, " 8"]  # dimensionless (I, W, E, V)
    hit: Bool[Array, ""]  # the milestone's condition fired
    stick: Bool[Array, ""]  # the stick condition fired (and the milestone's did not)
    steps: Int[Array, ""]
    failed: Int[Array, ""]  # 0 ok, 1 max steps, 2 other failure


def _velocity(y, args):
    # V is carried in the state, not recomputed as V- + C I: near stick V_tau is tiny, and the
    # difference of O(1) numbers would leave it only absolute precision (the stick event could then
    # not be located to a relative tolerance).
    return y[5:8]


def _vector_field(s, y, args):
    mu = args["mu"]
    V = y[5:8]
    vt = V[:2]
    w = safe_norm(vt)
    dI = jnp.concatenate([-mu * vt, w[None]])
    # component sums, not `C @ dI`: under vmap the product is a batched dot, a kernel of its own in
    # every stage of every step, where the sums fuse with the rest of the vector field
    dV = matvec(args["C"], dI)
    return jnp.concatenate([dI, (V[2] * w)[None], ((V[2] - mu * w) * w)[None], dV])


def _form_value(a, y):
    """A milestone condition, increasing through 0 at the milestone, encoded by the vector `a` so
    that one compiled solve serves every milestone and rule:

    - linear (`a[6] = 0`): `a[:5] . (V_n, |V_tau|, p, W, E) + a[5]`;
    - energetic (`a[6] = 1`, Stronge and Ivanov): `sign(p - p_a) sqrt(F - F_a) - k sqrt(-F_a)` with
      `F = W` (`a[9] = 0`) or `E` (`a[9] = 1`) and the anchor `(p_a, F_a) = (a[7], a[8])`, `k = a[10]`.
      `F - F_a` is quadratic at the anchor (`W` at `I1`, `E` at `I0`), so its square root is linear
      there: the root is simple for every coefficient, where `F - (1 - k^2) F_a` would have a double
      root at `k = 0` (docs/PAPER_NOTES.md, trap 8) on which Newton's method stalls.
    """
    V = y[5:8]
    w = safe_norm(V[:2])
    lin = a[0] * V[2] + a[1] * w + a[2] * y[2] + a[3] * y[3] + a[4] * y[4] + a[5]
    F = jnp.where(a[9] > 0.5, y[4], y[3])
    sq = jnp.sign(y[2] - a[7]) * safe_sqrt(jnp.maximum(F - a[8], 0.0)) - a[10] * safe_sqrt(-a[8])
    return jnp.where(a[6] > 0.5, sq, lin)


def _target(t, y, args, **kwargs):
    return _event_dtype(_form_value(args["a"], y))


def _stick(t, y, args, **kwargs):
    V = _velocity(y, args)
    return _event_dtype(args["delta"] - safe_norm(V[:2]))


def _first_of(t, y, args, **kwargs):
    """The milestone's condition and the stick condition as one: both rise through 0 at their event,
    so their maximum rises through 0 at the first of the two. One scalar condition lets the event be
    located by bisection on the step's bracket, which, unlike Newton's method, cannot leave the step
    or stall where a condition has a kink or a near-double root (grazing impacts, coefficients near
    0); and there is no pytree order of conditions to race (diffrax issue 639)."""
    return jnp.maximum(_target(t, y, args), _stick(t, y, args))


def _event_dtype(h):
    # diffrax pads untriggered conditions with a Python 0.0 (float64 when x64 is on): a float32
    # solve in an x64 process needs its condition values in the default float dtype.
    return h.astype(jnp.result_type(float))


def _stage(y0, a, active, Cn, vn, mu, opts: OdeOptions) -> StageResult:
    dtype = y0.dtype
    args = dict(C=Cn, v=vn, mu=mu, a=a, delta=jnp.asarray(opts.stick_tol, dtype))
    eps = jnp.finfo(dtype).eps
    root_tol = jnp.maximum(jnp.asarray(opts.rtol, dtype) * 1e-2, 16 * eps)
    # root tolerances follow rtol, an array (data): Bisection is annotated with floats
    bisection = optx.Bisection(rtol=root_tol, atol=root_tol, flip=False)  # pyright: ignore
    event = dfx.Event(
        _first_of,
        root_finder=bisection,
        direction=True,
    )
    # A stage whose condition already holds at its start (I0 within rounding of I1 when mu |V_tau| is
    # below the rounding of V_n at I1; a milestone or stick that the previous stage's root landed just
    # past) has reached its event there: the event only fires on a rise through 0, and would be missed.
    already = _first_of(None, y0, args) >= 0
    # An inactive stage (or one already there) is a zero-length solve: no steps, y unchanged.
    t1 = jnp.where(active & ~already, jnp.asarray(1e12, dtype), 0.0)
    term = dfx.ODETerm(_vector_field)
    # tolerances are arrays (data, traced under jit): PIDController is annotated with floats
    controller = dfx.PIDController(rtol=opts.rtol, atol=opts.atol)  # pyright: ignore[reportArgumentType]
    inner = _with_controller_tols(opts.solver, controller)
    sol = dfx.diffeqsolve(
        term,
        _KeepStepStart(inner),
        t0=jnp.zeros((), dtype),
        t1=t1,
        dt0=None,
        y0=y0,
        args=args,
        saveat=dfx.SaveAt(t1=True, solver_state=True),
        stepsize_controller=controller,
        event=event,
        max_steps=opts.max_steps,
        adjoint=dfx.ForwardMode() if opts.adjoint is None else opts.adjoint,
        throw=False,
    )
    fired = active & (already | sol.event_mask)  # pyright: ignore
    ran = fired & ~already & (sol.stats["num_steps"] > 0)  # pyright: ignore
    y = _polish(term, _steppable(inner), sol, args, ran)
    hit_t = _target(None, y, args) >= _stick(None, y, args)
    hit = fired & hit_t
    stick = fired & (~hit_t)
    res = sol.result
    ok = (res == dfx.RESULTS.successful) | (res == dfx.RESULTS.event_occurred)
    failed = jnp.where(ok, 0, jnp.where(res == dfx.RESULTS.max_steps_reached, 1, 2))
    failed = jnp.where(active, failed, 0)
    steps = jnp.asarray(sol.stats["num_steps"], jnp.int32)  # pyright: ignore
    return StageResult(y, hit, stick, steps, jnp.asarray(failed, jnp.int32))


def polish_event(term, solver, sol, args, ran, vector_field, condition):
    """The state at the event, re-stepped from the start of the last accepted step to the event's
    time (which the bisection found on the dense output), then moved by one Newton step of the event
    `condition` along `vector_field` onto the condition's root on the accurate trajectory. Returns
    the state and the time there. Shared by every event-terminated solve of the package (the slip
    phase here, the compliant contact's phases): a dense output is less accurate than its steps.

    The Newton step is linear in the (stopped) bisection time, so the derivative of the result is the
    implicit-function one, `-(dh/dtheta) / (dh/ds)`, whichever time the bisection returned.
    """
    y_dense = sol.ys[-1]
    s_dense = sol.ts[-1]
    _, t_k, y_k, state_k = sol.solver_state
    s_e = jax.lax.stop_gradient(s_dense)
    t_k = jax.lax.stop_gradient(t_k)
    y_acc, *_ = solver.step(term, t_k, s_e, y_k, args, state_k, False)
    f = vector_field(s_e, y_acc, args)
    g, dg = jax.jvp(lambda y: condition(None, y, args), (y_acc,), (f,))
    # The correction is the dense output's error divided by the condition's slope: tiny next to the
    # step. Where the slope nearly vanishes (a near-double root, an event at the step's very start)
    # the re-stepped state is kept as it is.
    ds = safe_div(-g, dg, dg > 0, 0.0).astype(y_acc.dtype)  # conditions are in the default dtype
    ds = jnp.where(jnp.abs(ds) <= 1e-3 * (s_e - t_k), ds, 0.0)
    return jnp.where(ran, y_acc + f * ds, y_dense), jnp.where(ran, s_e + ds, s_dense)


def _polish(term, solver, sol, args, ran):
    return polish_event(term, solver, sol, args, ran, _vector_field, _first_of)[0]


def _close_sliver(y, Cn, vn, mu):
    """From `|V_tau| = stick_tol` to `V_tau = 0` along the current direction (exact to first order in
    the remaining turn of theta)."""
    V = y[5:8]
    vt = V[:2]
    w = safe_norm(vt)
    theta = jnp.where(w > 0, vt / jnp.where(w > 0, w, 1.0), 0.0)
    d = jnp.concatenate([-mu * theta, jnp.ones((1,), y.dtype)])
    b = Cn @ d
    rate = jnp.dot(b[:2], theta)
    dp = safe_div(w, -rate, rate < 0, 0.0)
    Z = V[2] - mu * w
    phi = jnp.dot(d, b)
    I = y[:3] + d * dp
    W = y[3] + (V[2] + 0.5 * b[2] * dp) * dp
    E = y[4] + (Z + 0.5 * phi * dp) * dp
    return jnp.concatenate([I, W[None], E[None], vn + Cn @ I])


def _to_point(y, iscale, wscale) -> Point:
    return Point(y[:3] * iscale, y[3] * wscale, y[4] * wscale)


def _to_state(pt: Point, iscale, wscale, Cn, vn):
    I = pt.I / iscale
    return jnp.concatenate([I, (pt.W / wscale)[None], (pt.E / wscale)[None], vn + Cn @ I])


def _end_form(rule: RuleSpec, vn, I1y, I0y, dtype):
    """The end condition (see `_form_value`), in dimensionless units, given the (dimensionless)
    states at `I1` and `I0`."""
    k = rule.k
    z = jnp.zeros((), dtype)
    one = jnp.ones((), dtype)
    forms = [
        _form([one, z, z, z, z, k * vn[2]], dtype),  # Newton: V_n - e |V_n-|
        _form([z, z, one, z, z, -(1.0 + k) * I1y[2]], dtype),  # Poisson: p - (1 + kappa) I1
        _form([z] * 6, dtype, sq=(I1y[2], I1y[3], 0.0, k)),  # Stronge: W from I1
        _form([z] * 6, dtype, sq=(I0y[2], I0y[4], 1.0, k)),  # Ivanov: E from I0
    ]
    return jnp.select([rule.kind == i for i in range(4)], forms)


def _form(lin, dtype, sq=None):
    z = jnp.zeros((), dtype)
    if sq is None:
        tail = [z, z, z, z, z]
    else:
        pa, Fa, which, k = sq
        tail = [jnp.ones((), dtype), pa, Fa, jnp.asarray(which, dtype), k]
    return jnp.stack([jnp.asarray(x, dtype) for x in list(lin) + tail])


def _where_point(c, a: Point, b: Point) -> Point:
    return jax.tree_util.tree_map(lambda x, y: jnp.where(c, x, y), a, b)


def ode_path(
    C: Mat,
    v: Vec,
    mu: Scalar,
    rule: RuleSpec,
    opts: OdeOptions,
    active: Bool[Array, ""] | bool = True,
) -> tuple[Path, Int[Array, ""], Int[Array, ""]]:
    """The path of a 3-D contact whose slip direction turns: the slip phase integrated, the phase after
    stick (stick, or slip resumed along `theta0`) in closed form.

    `active = False` makes every solve zero-length (the rows of a vmapped batch that take the closed
    form must not keep the batch's while loop running); the result is then finite and meaningless.

    **Returns:** `(path, num_steps, failed)` with `failed` 0 (fine), 1 (max steps) or 2 (other).
    """
    dtype = C.dtype
    vscale = safe_norm(v)
    cscale = jnp.trace(C) / 3.0
    Cn = C / cscale
    vn = v / vscale
    iscale = vscale / cscale
    wscale = vscale * vscale / cscale
    inf = jnp.asarray(jnp.inf, dtype)

    z = jnp.zeros((), dtype)
    one = jnp.ones((), dtype)
    y_start = jnp.concatenate([jnp.zeros(5, dtype), vn])
    bl = blocks(C)
    d2, can_stick = after_stick_direction(bl, mu)
    a0 = _form([one, z, z, z, z, z], dtype)  # stage 0: end of compression, V_n = 0
    a1 = _form([one, -mu, z, z, z, z], dtype)  # stage 1: energy minimum, Z = V_n - mu |V_tau|

    def plan(r0: StageResult, r1: StageResult):
        """What stages 0 and 1 imply: the milestones they missed (on the phase after stick, if the
        slip phase already stopped) and where stage 2, the rule's end, starts."""
        stuck01 = r0.stick | r1.stick
        y_stick01 = _close_sliver(jnp.where(r0.stick, r0.y, r1.y), Cn, vn, mu)
        tail01 = make_phase(C, v, _to_point(y_stick01, iscale, wscale), d2, inf)
        I1 = _where_point(
            r0.hit, _to_point(r0.y, iscale, wscale), at(tail01, find_compression_end(tail01).x)
        )
        I0 = _where_point(
            r1.hit, _to_point(r1.y, iscale, wscale), at(tail01, find_min_energy(tail01).x)
        )
        y_I1 = _to_state(I1, iscale, wscale, Cn, vn)
        y_I0 = _to_state(I0, iscale, wscale, Cn, vn)
        # Stage 2 starts from the latest checkpoint of the slip phase at which the end condition has
        # not yet been met (every end condition increases along the path). A coefficient of 0 ends
        # at the anchor itself (I1, or I0 for Ivanov's rule): no solve.
        a2 = _end_form(rule, vn, y_I1, y_I0, dtype)
        h_start = _form_value(a2, y_start)
        h_I1 = _form_value(a2, r0.y)
        h_I0 = _form_value(a2, r1.y)
        h_stick = _form_value(a2, y_stick01)
        c_start = h_start <= 0
        c_I1 = r0.hit & (h_I1 <= 0)
        c_I0 = r1.hit & (h_I0 <= 0)
        end_in_tail01 = stuck01 & (h_stick <= 0)
        at_anchor = rule.k == 0
        active2 = jnp.asarray(active) & (~end_in_tail01) & (~at_anchor) & (c_start | c_I1 | c_I0)
        y2 = jnp.where(c_I0, r1.y, jnp.where(c_I1, r0.y, y_start))
        return I1, I0, stuck01, y_stick01, a2, y2, active2, at_anchor

    # The three stages run as one scanned solve: one compiled diffeqsolve instead of three.
    def body(results: StageResult, stage):
        r0 = jax.tree_util.tree_map(lambda x: x[0], results)
        r1 = jax.tree_util.tree_map(lambda x: x[1], results)
        *_, a2, y2, active2, _ = plan(r0, r1)
        y0 = jnp.select([stage == 0, stage == 1], [y_start, r0.y], y2)
        a = jnp.select([stage == 0, stage == 1], [a0, a1], a2)
        act = jnp.select([stage == 0, stage == 1], [jnp.asarray(active), r0.hit], active2)
        r = _stage(y0, a, act, Cn, vn, mu, opts)
        results = jax.tree_util.tree_map(lambda xs, x: xs.at[stage].set(x), results, r)
        return results, None

    empty = StageResult(
        jnp.zeros((3, 8), dtype),
        jnp.zeros(3, bool),
        jnp.zeros(3, bool),
        jnp.zeros(3, jnp.int32),
        jnp.zeros(3, jnp.int32),
    )
    results, _ = jax.lax.scan(body, empty, jnp.arange(3))
    r0, r1, r2 = (jax.tree_util.tree_map(lambda x, i=i: x[i], results) for i in range(3))
    I1, I0, stuck01, y_stick01, *_, at_anchor = plan(r0, r1)

    stuck = stuck01 | r2.stick
    y_stick = jnp.where(stuck01, y_stick01, _close_sliver(r2.y, Cn, vn, mu))
    stick_point = _to_point(y_stick, iscale, wscale)
    tail = make_phase(C, v, stick_point, d2, inf)
    end_tail = at(tail, find_end(tail, rule, v, I1, I0).x)
    end = _where_point(r2.hit, _to_point(r2.y, iscale, wscale), end_tail)
    anchor = _where_point(rule.kind == RULE_KINDS["ivanov"], I0, I1)
    end = _where_point(at_anchor, anchor, end)

    p_stick = jnp.where(stuck, stick_point.p, inf)
    steps = r0.steps + r1.steps + r2.steps
    failed = jnp.maximum(jnp.maximum(r0.failed, r1.failed), r2.failed)
    return Path(I1, I0, end, p_stick, can_stick), steps, failed
