"""`jaximpact.solve`: one contact, validated, solved on the cheapest exact path, assembled."""

import functools
import typing
from typing import TYPE_CHECKING, Any

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from ._closed_form import (
    Path,
    _end_impulse,
    closed_form_path,
    frictionless_path,
    hand_derived,
    turn_rate,
)
from ._gather import gathered
from ._options import _KVAERNO5, METHODS, Method, SolveOptions, options_from
from ._restitution import (
    RULE_KINDS,
    AbstractRule,
    RuleSpec,
    _is_concrete,
    check_numeric,
    rule_spec,
)
from ._safe_math import (
    cut_where,
    masked,
    matvec,
    row_code,
    row_flags,
    safe_div,
    safe_norm,
    safe_sqrt,
    stack,
    vdot,
)
from ._slip_angle import AngleOptions, angle_path
from ._slip_ode import OdeOptions, ode_path
from ._solution import Coefficients, Solution, Status
from ._validation import (
    _FAILURE_MESSAGES,
    _MESSAGES,
    _check_shapes,
    _float_dtype,
    _invalid_codes,
    _raise_eagerly,
    sym_entry,
)

if TYPE_CHECKING:
    from ._compliance import AbstractCompliance, CompliantSolution

_ = _KVAERNO5  # re-exported for callers of the old name
PathChoice = Method  # the old name of the method's type


def default_tolerances(dtype) -> dict[str, float]:
    """The accuracy defaults for a dtype: the ODE path is then within 10 x rtol relative to the impulse,
    1e-10 in float64 and 1e-4 in float32 (tested; measured 1.1e-11 and 3.2e-5: the README's accuracy
    table)."""
    if jnp.dtype(dtype) == jnp.float64:
        return dict(rtol=1e-11, atol=1e-13)
    return dict(rtol=1e-5, atol=1e-7)


def default_solver(dtype) -> dfx.AbstractAdaptiveSolver:
    """Dopri8 in float64 (3x to 7x fewer mean steps than Tsit5 at rtol 1e-9 to 1e-12 on random turning
    contacts, and at equal rtol a far smaller error: benchmarks/README.md); Tsit5 in float32, where an
    8th-order method has nothing to gain."""
    return dfx.Dopri8() if jnp.dtype(dtype) == jnp.float64 else dfx.Tsit5()


def stick_threshold(rtol, atol, stick_tol) -> Float[Array, ""]:
    """The slip speed (relative to `|V-|`) at which the slip phase is closed analytically.

    The closure's error is a small fraction of the threshold (measured: 1-6 %), so the default is
    `10 rtol`. The threshold must stay well above `atol`: below the integrator's absolute resolution
    of `V_tau` the stick condition can never be met and the solve chatters into `max_steps` (this is
    what made loose tolerances slow). So it is never less than `100 atol`.
    """
    base = 10.0 * jnp.asarray(rtol) if stick_tol is None else jnp.asarray(stick_tol)
    return jnp.maximum(base, 100.0 * jnp.asarray(atol))


def ode_options(
    dtype, *, rtol=None, atol=None, solver=None, max_steps=4096, stick_tol=None, adjoint=None
) -> OdeOptions:
    """The slip-phase integration options of `solve` (its arguments of the same names; `None`
    takes the dtype's defaults, and an `adjoint` of `None` stays `None`: the slip phase's
    derivative by forward mode, `_integrate_gathered`), validated."""
    tols = default_tolerances(dtype)
    # Tolerances are data, not static structure: arrays (traced under jit or vmap, or concrete), so
    # one compiled solve serves every rtol (a Python float would be a new compilation per value).
    rtol_ = jnp.asarray(tols["rtol"] if rtol is None else rtol, dtype)
    atol_ = jnp.asarray(tols["atol"] if atol is None else atol, dtype)
    for name, tol in (("rtol", rtol_), ("atol", atol_)):
        if jnp.ndim(tol) != 0:
            raise ValueError(f"{name} must be a scalar; got shape {jnp.shape(tol)}")
        if _is_concrete(tol) and not (np.isfinite(float(tol)) and float(tol) > 0):
            raise ValueError(f"{name} must be a finite number > 0; got {float(tol)}")
    return OdeOptions(
        solver=default_solver(dtype) if solver is None else solver,
        rtol=rtol_,
        atol=atol_,
        max_steps=max_steps,
        stick_tol=stick_threshold(rtol_, atol_, stick_tol).astype(dtype),
        adjoint=adjoint,
    )


def _differentiation_modes(*xs) -> tuple[bool, bool]:
    """Whether any of `xs` is being differentiated in forward mode (`jax.jvp`, `jax.jacfwd`: a JVP
    tracer) and whether in reverse mode (`jax.grad`, `jax.vjp`, `jax.jacrev`: a linearize tracer),
    read from the chain of tracers that wrap each leaf. A transformation applied outside a `jax.jit`
    that encloses the call is not visible here (inside the jit the leaves are plain jaxpr tracers)."""
    forward = reverse = False
    for leaf in jax.tree_util.tree_leaves(xs):
        x = leaf
        while isinstance(x, jax.core.Tracer):  # pyright: ignore[reportAttributeAccessIssue]
            name = type(x).__name__
            forward |= name == "JVPTracer"
            reverse |= name == "LinearizeTracer"
            inner = getattr(x, "primal", None)
            if inner is None:
                inner = getattr(x, "val", None)
            x = inner
    return forward, reverse


def default_adjoint(*xs) -> dfx.AbstractAdjoint:
    """The diffrax adjoint of the compliant contact's integration when `solve` is not given one
    (the rigid slip phase differentiates itself in forward mode, `_integrate_gathered`): reverse mode
    (`RecursiveCheckpointAdjoint`, a `custom_vjp` that forward mode cannot go through) unless the
    inputs `xs` are differentiated in forward mode only (`jax.jvp`, `jax.jacfwd` around the call):
    then `ForwardMode`, so that both modes work with the defaults."""
    forward, reverse = _differentiation_modes(*xs)
    if forward and not reverse:
        return dfx.ForwardMode()
    return dfx.RecursiveCheckpointAdjoint()


@typing.overload
def solve(
    C: Float[ArrayLike, "dim dim"],
    v_minus: Float[ArrayLike, " dim"],
    *,
    mu: Float[ArrayLike, ""] | float | None,
    rule: AbstractRule | RuleSpec,
    options: SolveOptions | None = None,
    compliance: None = None,
    throw: bool = True,
    **option_keywords: Any,
) -> Solution: ...


@typing.overload
def solve(
    C: Float[ArrayLike, "dim dim"],
    v_minus: Float[ArrayLike, " dim"],
    *,
    mu: Float[ArrayLike, ""] | float | None,
    rule: AbstractRule | RuleSpec,
    options: SolveOptions | None = None,
    compliance: "AbstractCompliance",
    throw: bool = True,
    **option_keywords: Any,
) -> "CompliantSolution": ...


def solve(
    C: Float[ArrayLike, "dim dim"],
    v_minus: Float[ArrayLike, " dim"],
    *,
    mu: Float[ArrayLike, ""] | float | None,
    rule: AbstractRule | RuleSpec,
    options: SolveOptions | None = None,
    compliance: "AbstractCompliance | None" = None,
    throw: bool = True,
    **option_keywords: Any,
) -> "Solution | CompliantSolution":
    """Solve one collision with Coulomb friction in impulse space.

    The relative contact velocity is `V = V- + C I` (2.3). With the normal impulse `p = I_n` as the
    independent variable the impulse slips with `dI_tau/dp = -mu theta` (1.3), sticks along the line of
    no slip `s = C^-1 n` when friction can hold, or resumes slip in the fixed direction `theta0` of (3.6)
    when it cannot; the collision ends where `rule` says.

    Planar contacts, frictionless ones and 3-D contacts whose slip direction cannot turn (no initial
    slip, `mu = 0`, or slip along an invariant direction) are solved in closed form; only a turning 3-D
    slip phase is integrated (diffrax, with events), and everything after stick is closed form again.

    **Arguments:**

    - `C`: the inverse effective mass at the contact, symmetric positive definite, `(3, 3)` with
        components ordered `(t1, t2, n)` or `(2, 2)` for a planar contact ordered `(t, n)`.
    - `v_minus`: the relative contact velocity before impact, in the same frame (`V_n- < 0` approaches).
    - `mu`: the friction coefficient (`>= 0`). `None` (or a Python `0`) states statically that the
        contact is frictionless: no friction machinery is built.
    - `rule`: [`jaximpact.Newton`][], [`jaximpact.Poisson`][], [`jaximpact.Stronge`][] or
        [`jaximpact.Ivanov`][]; or a [`jaximpact.RuleSpec`][] `(kind, coefficient)` of arrays, so that
        one compiled solve serves a batch that mixes rules (`jaximpact.RULE_KINDS` names the kinds).
    - `options`: a [`jaximpact.SolveOptions`][]: the tolerances `rtol`, `atol`, the `solver`,
        `max_steps`, `stick_tol`, the `method` (`"auto"`, `"closed_form"`, `"ode"` or `"angle"`),
        the `stiff_solver` and the `adjoint` (each field's meaning and default there). Default:
        `SolveOptions()`.
    - `**option_keywords`: the same fields as keywords, a shorthand: `solve(C, v, mu=mu,
        rule=rule, rtol=1e-8, method="ode")` is `solve(C, v, mu=mu, rule=rule,
        options=SolveOptions(rtol=1e-8, method="ode"))`, the same compiled program and the same
        numbers. Keywords and `options=` together are a `TypeError` (one way per call:
        `options.replace(rtol=...)` changes a field of an options object). `path=` is the
        deprecated old name of `method=` (a `DeprecationWarning`).
        The tolerances are data, not static options: a Python float or an array (also a traced
        one, under `jit`/`vmap`); one compiled solve serves every value. About `adjoint`'s
        default (`None`): the integrated slip phase is differentiated in forward mode in every
        mode, its Jacobian in the inputs being differentiated applied as a linear map (reverse
        mode transposes it), so that `jax.grad`, `jax.jacrev`, `jax.jvp` and `jax.jacfwd` work
        in any order with `jit` and `vmap`. A diffrax adjoint given is used as given:
        `diffrax.RecursiveCheckpointAdjoint()` differentiates the integration backwards (reverse
        mode only: a `jax.jvp` through it fails with JAX's "can't apply forward-mode autodiff
        (jvp) to a custom_vjp function"), `diffrax.ForwardMode()` forwards (forward mode only).
        With `compliance`, `None` is `ForwardMode` when the call's inputs are differentiated in
        forward mode only (`jax.jvp`, `jax.jacfwd` around `solve`), else
        `RecursiveCheckpointAdjoint`; a forward-mode transformation applied outside a `jax.jit`
        that encloses `solve` cannot be seen from inside, and needs `diffrax.ForwardMode()` there.
    - `compliance`: `None` (default: the rigid contact of the paper, unchanged: no compliant code
        is traced) or a compliant contact law, [`jaximpact.HertzMindlin`][] or
        [`jaximpact.LinearSpring`][]: then the collision is solved in time by
        [`jaximpact.solve_compliant`][] (the module `_compliance`'s equations), with the
        tolerances, `solver`, `max_steps`, `max_phases` and `adjoint` of `options` (`None` fields
        take the compliant defaults: [`jaximpact.default_compliant_tolerances`][], Dopri5).
        `stick_tol` and `stiff_solver` have no meaning there and are not used; a `method` other
        than `"auto"` is a `ValueError`. Only `rule=Stronge(eta)` has a meaning for a compliant
        contact: another rule is a `ValueError` naming what to use. A static choice per call.
    - `throw`: raise on bad input, solver failure or overflow (when the inputs are concrete, as a
        Python error whose text is the message: `ValueError` for bad input and overflow,
        `RuntimeError` for a failed integration; through `equinox.error_if` under `jit`); with
        `throw=False` the failure is reported in `status`, per row under `jax.vmap`, and the other
        rows are untouched.
        A non-numeric argument (a string, `None` for `C`, a ragged nested list) is a `TypeError` or
        `ValueError` naming the argument, whatever `throw` says.

    **Errors under `jax.jit`.** Inside a jitted function the check runs on the device and the error
    surfaces as JAX's `JaxRuntimeError`, whose text holds the library's message (it names the
    argument and the fix) after the callback's traceback. Wrapping the function in
    `equinox.filter_jit` instead of `jax.jit` gives a short `EquinoxRuntimeError` with the message
    and the call site; the environment variable `EQX_ON_ERROR` changes what happens
    (`EQX_ON_ERROR=nan` returns NaN instead of raising, `EQX_ON_ERROR=breakpoint` opens a debugger);
    `throw=False` returns the problem as the row's `status`.

    **Returns:**

    A [`jaximpact.Solution`][]; with `compliance`, the [`jaximpact.CompliantSolution`][] of
    [`jaximpact.solve_compliant`][] (its own fields: the contact time, the stick/slip transitions;
    the rigid model's milestones `p_stick`, `p_min_energy` and its coefficients have no counterpart
    there, so the two results are not one type; both have `impulse`, `v_plus`, `energy_change`,
    `p_compression`, `num_steps` and `status`). A separating or resting contact (`V_n- >= 0`) is no impact: zero
    impulse, `V+ = V-`, status `no_impact`, coefficients NaN. Two outcomes of valid inputs are not
    a success: `overflow` (a result is not finite; raised with `throw=True`) and
    `still_approaching` (the rule's end leaves `V_n+ < 0`: Ivanov's `eta < 0` can; the values are
    the formula's, kept; never raised, since the inputs are valid: check `Solution.ok`).
    """
    options = options_from(options, option_keywords, "jaximpact.solve")
    if compliance is not None:
        return _solve_compliant(C, v_minus, mu, rule, options, compliance, throw)
    rtol, atol, solver = options.rtol, options.atol, options.solver
    max_steps, stick_tol, path = options.max_steps, options.stick_tol, options.method
    stiff_solver, adjoint = options.stiff_solver, options.adjoint
    check_numeric(C, "jaximpact.solve: C", "a (3, 3) or (2, 2) array")
    check_numeric(v_minus, "jaximpact.solve: v_minus", "a vector of 3 (or 2) numbers")
    if mu is not None:
        check_numeric(mu, "jaximpact.solve: mu", "a number (or None for no friction)")
    if isinstance(rule, RuleSpec):
        check_numeric(rule.k, "jaximpact.solve: the rule's coefficient", "a number")
    C = jnp.asarray(C)
    v = jnp.asarray(v_minus)
    frictionless = mu is None or (isinstance(mu, (int, float)) and float(mu) == 0.0)
    dtype = _float_dtype(C, v) if frictionless else _float_dtype(C, v, mu)
    C = C.astype(dtype)
    v = v.astype(dtype)
    _check_shapes(C, v)
    muv = None
    if not frictionless:
        muv = jnp.asarray(mu, dtype)
        if jnp.ndim(muv) != 0:
            raise ValueError(
                f"mu must be a scalar per contact (use jax.vmap for a batch); got {muv.shape}"
            )
    if isinstance(rule, RuleSpec):
        # rules as data (kind, coefficient): one compiled solve for a batch that mixes rules
        spec = RuleSpec(jnp.asarray(rule.kind, jnp.int32), jnp.asarray(rule.k, dtype))
        lo = jnp.where(spec.kind == RULE_KINDS["ivanov"], -1.0, 0.0).astype(dtype)
        hi = jnp.ones((), dtype)
    elif isinstance(rule, AbstractRule):
        spec = rule_spec(rule, dtype)
        # A rule class is static (its kind a Python int): only its own end is built (`find_end`),
        # a smaller program that compiles faster (issue 12); a `RuleSpec` keeps the kind as data.
        spec = spec._replace(kind=int(RULE_KINDS[rule.name]))
        lo, hi = (jnp.asarray(b, dtype) for b in rule.bounds)
    else:
        raise TypeError(
            "rule must be one of jaximpact.Newton(e), Poisson(kappa), Stronge(eta), Ivanov(eta); "
            f"got {type(rule).__name__}"
        )
    k = spec.k
    if jnp.ndim(k) != 0:
        raise ValueError(
            "the rule's coefficient must be a scalar per contact (use jax.vmap for a batch)"
        )
    assert path in METHODS  # SolveOptions validated it
    opts = ode_options(
        dtype,
        rtol=rtol,
        atol=atol,
        solver=solver,
        max_steps=max_steps,
        stick_tol=stick_tol,
        adjoint=adjoint,
    )
    opts_stiff = (
        None
        if stiff_solver is None
        else eqx.tree_at(lambda o: o.solver, opts, stiff_solver, is_leaf=lambda x: x is None)
    )

    if path == "auto" and C.shape[0] == 3 and muv is not None and _angle_is_accurate(rtol, dtype):
        path = "angle"
    concrete = all(_is_concrete(x) for x in (C, v, k) + (() if muv is None else (muv,)))
    if throw and concrete:
        _raise_eagerly(C, v, muv, k, lo, hi, rule)
    # Which slip-phase solvers to build (static): with concrete data only the one needed.
    if opts_stiff is None or C.shape[0] == 2 and path != "ode":
        stiff_mode = "explicit"
    elif _is_concrete(C):
        eig = np.linalg.eigvalsh(0.5 * (np.asarray(C) + np.asarray(C).T))
        stiff_mode = "stiff" if eig[-1] > STIFF_CONDITION * abs(eig[0]) else "explicit"
    else:
        stiff_mode = "both"
    if not (throw and concrete):
        return _solve_impl(C, v, muv, spec, lo, hi, opts, opts_stiff, path, throw, stiff_mode)
    # Concrete inputs, already validated: the failures that only the solve finds (max_steps,
    # diffrax, overflow) are raised here, as Python errors whose first line is the message (the
    # same compiled program as throw=False).
    sol = _solve_impl(C, v, muv, spec, lo, hi, opts, opts_stiff, path, False, stiff_mode)
    code = int(np.asarray(sol.status_code))
    failures = {
        int(Status.max_steps_reached._value): (RuntimeError, 0),  # pyright: ignore
        int(Status.solver_failed._value): (RuntimeError, 1),  # pyright: ignore
        int(Status.overflow._value): (ValueError, 2),  # pyright: ignore
    }
    if code in failures:
        err, i = failures[code]
        raise err(_FAILURE_MESSAGES[i])
    return sol


def _solve_compliant(C, v_minus, mu, rule, options: SolveOptions, compliance, throw):
    """`solve(..., compliance=...)`: the compliant contact of `_compliance`, with the options'
    tolerances, solver, step limits and adjoint (imported here: the rigid solve never loads it)."""
    from ._compliance import AbstractCompliance, solve_compliant

    if not isinstance(compliance, AbstractCompliance):
        raise TypeError(
            "jaximpact.solve: compliance must be None (the rigid contact), jaximpact.HertzMindlin "
            f"or jaximpact.LinearSpring; got {type(compliance).__name__}"
        )
    if options.method != "auto":
        raise ValueError(
            f"jaximpact.solve: method={options.method!r} chooses a path of the rigid solve; a "
            "compliant contact is always integrated in time: leave method='auto' (or pass "
            "compliance=None for the rigid model)"
        )
    mu = 0.0 if mu is None else mu
    adjoint = None
    if options.adjoint is None:
        leaves = [x for x in (C, v_minus, mu) if x is not None]
        adjoint = default_adjoint(*leaves, compliance, rule)
    return solve_compliant(
        C,
        v_minus,
        mu=mu,
        compliance=compliance,
        rule=rule,
        throw=throw,
        **options.compliant_kwargs(adjoint),
    )


def _closed_form_only(C, muv, path) -> bool:
    """Whether `solve` takes a closed form for every row (statically): frictionless, planar (but for
    `method="ode"`), or `method="closed_form"`. Then no integrator is built at all, and the rows run as
    one fused kernel (`_fused.rows`)."""
    return muv is None or path == "closed_form" or (C.shape[0] == 2 and path != "ode")


@eqx.filter_jit
def _solve_impl(C, v, muv, spec, lo, hi, opts, opts_stiff, path, throw, stiff_mode):
    stand_in = not _closed_form_only(C, muv, path)
    sol = _solve_rows(
        C, v, muv, spec, lo, hi, opts.rtol, opts, opts_stiff, path, stiff_mode, stand_in
    )
    if throw:
        # Raised on the whole solution (every output carries the check, so none can be used without
        # it): invalid input (the status is the validation's code) and the failures that only the
        # solve finds (max_steps, diffrax, overflow). Checked after the solve rather than on `C`
        # before it, so that no value of the row depends on the validation (issue 12).
        status = sol.status._value  # pyright: ignore
        codes = sorted(_MESSAGES)
        fails = (
            Status.max_steps_reached._value,  # pyright: ignore
            Status.solver_failed._value,  # pyright: ignore
            Status.overflow._value,  # pyright: ignore
        )
        every = codes + [int(f) for f in fails]
        msgs = [_MESSAGES[c] for c in codes] + list(_FAILURE_MESSAGES)
        hit = [status == c for c in every]
        index = functools.reduce(
            lambda acc, i: jnp.where(hit[i], i, acc), range(len(every)), jnp.zeros((), jnp.int32)
        )
        sol = eqx.branched_error_if(sol, functools.reduce(jnp.logical_or, hit), index, msgs)
    return sol


def _solve_rows(C, v, muv, spec, lo, hi, rtol, opts, opts_stiff, path, stiff_mode, stand_in=True):
    """One row of `solve`, without raising: the validated, solved, assembled and masked `Solution`
    with its status."""
    dtype = C.dtype
    k = spec.k
    code = _invalid_codes(C, v, muv, k, lo, hi)
    invalid = code != 0
    no_impact = (~invalid) & (v[-1] >= 0)
    bad = invalid | no_impact

    flags = row_code(invalid, no_impact, dtype)
    stored = False  # whether `flags` is an output of a derivative program's main loop
    end_impulse = None
    if stand_in:
        # Rows that are not solved get safe stand-in data, so that nothing they compute (values or
        # gradients) is NaN and no while loop of a vmapped batch is kept running by them.
        dim = C.shape[0]
        eye = jnp.eye(dim, dtype=dtype)
        v_safe = jnp.zeros(dim, dtype).at[-1].set(-1.0)
        Cw = jnp.where(bad, eye, 0.5 * (C + C.T))
        vw = jnp.where(bad, v_safe, v)
        muw = None if muv is None else jnp.where(bad, 0.0, muv)
        kw = jnp.where(bad, 0.5, k)
    else:
        # The closed form alone (no loop to keep short) runs on the data as given: stand-ins would
        # make every value depend on the validation, which XLA's CPU backend then recomputes in each
        # loop of the program (it ends a loop at every division used twice); that was 3/4 of the
        # planar program's flops (issue 12). A bad row's values are replaced by the mask below, and
        # its derivatives are cut at both ends: the mask's select gives its outputs a zero tangent
        # (forward mode), and the guard here gives its inputs a zero cotangent (reverse mode), so a
        # NaN partial inside never meets a nonzero factor. `cut_where` is `x` as a value, so the
        # forward program does not change; its derivative (and the mask's, `masked`) reads the row's
        # flags from memory rather than redoing the validation in every loop.
        if muv is not None and hand_derived(spec, C.shape[0]):
            # The end impulse with its hand-written derivative, on the data as given (it cuts a bad
            # row's tangents itself), from `C`'s own components: under `vmap` an array computed
            # from `C` and then sliced three ways is written to memory ahead of a derivative
            # program's loop (XLA's CPU backend counts each slice's uses as duplicated code),
            # whereas these fuse into it. Its loop also stores the row's flags, which every other
            # derivative of the row then reads: no loop of the program redoes the validation.
            entries = tuple(sym_entry(C, i, j) for i, j in ((0, 0), (0, 1), (1, 1)))
            *end_impulse, flags = _end_impulse(int(spec.kind), *entries, v[0], v[1], muv, k, flags)
            stored = True

        def guard(x):
            return cut_where(x, flags, stored)

        Cw = guard(0.5 * (C + C.T))
        vw = guard(v)
        muw = None if muv is None else guard(muv)
        kw = guard(k)
    rw = spec._replace(k=kw)

    path_, steps, failed, used_ode = _solve_path(
        Cw, vw, muw, rw, opts, path, opts_stiff, stiff_mode, end_impulse
    )
    sol = _assemble(Cw, vw, muw, path_, steps, used_ode)

    # Outcomes that are not a success although the inputs are valid: a result that overflowed the
    # dtype, and bodies still approaching after the impact (a rule's formula can end the collision
    # in compression: Ivanov's eta < 0). Rounding (closed form) and the integration's accuracy
    # (rtol) are allowed for before V_n+ counts as approaching.
    solved = ~bad
    overflow = solved & ~_finite_result(sol)
    eps = jnp.finfo(dtype).eps
    slack = jnp.maximum(64 * eps, 100 * rtol) * safe_norm(v)
    approaching = solved & ~overflow & (sol.v_plus[-1] < -slack)
    status = jnp.where(
        invalid,
        code,
        jnp.where(
            no_impact,
            Status.no_impact._value,  # pyright: ignore
            jnp.where(
                failed == 1,
                Status.max_steps_reached._value,  # pyright: ignore
                jnp.where(
                    failed == 2,
                    Status.solver_failed._value,  # pyright: ignore
                    jnp.where(
                        overflow,
                        Status.overflow._value,  # pyright: ignore
                        jnp.where(approaching, Status.still_approaching._value, 0),  # pyright: ignore
                    ),
                ),
            ),
        ),
    )
    sol = _mask(sol, v, flags, stored)
    status = jnp.asarray(status, jnp.asarray(Status.successful._value).dtype)  # pyright: ignore
    return eqx.tree_at(lambda s: s.status._value, sol, status)  # pyright: ignore


STIFF_CONDITION = 1e5

# The loop-free slip-angle path's accuracy (relative, impulse) is within 10 x rtol from these rtol on:
# float64 at most 1.9e-10 on the tests' random turning contacts (7e-11 on the benchmark's 10,000),
# float32 within 1.5e-6 on 99.9 % of 10,000 random contacts (the largest 2.2e-4, at every node count:
# rounding; README, "Accuracy"). `method="auto"` takes it where the rtol asked for is no tighter;
# the diffrax path otherwise.
ANGLE_RTOL = {"float64": 1e-10, "float32": 1e-5}


def _angle_is_accurate(rtol, dtype) -> bool:
    """Whether `method="auto"` may solve a turning 3-D slip by the slip angle at the rtol asked for
    (`None`: the dtype's default; a traced rtol: no, the integration meets any)."""
    if rtol is None:
        rtol = default_tolerances(dtype)["rtol"]
    if not _is_concrete(rtol):
        return False
    return float(rtol) >= ANGLE_RTOL[jnp.dtype(dtype).name]


def _finite_result(sol: Solution):
    """Whether every value of a solved row that must be finite is (p_stick and the coefficients may
    be NaN by definition)."""
    dim = sol.impulse.shape[0]
    ok = jnp.isfinite(sol.impulse[0]) & jnp.isfinite(sol.v_plus[0])
    for x in (
        *(sol.impulse[i] for i in range(1, dim)),
        *(sol.v_plus[i] for i in range(1, dim)),
        sol.energy_change,
        sol.energy_change_integral,
        sol.normal_work,
        sol.p_end,
    ):
        ok = ok & jnp.isfinite(x)
    return ok


def _solve_path(C, v, mu, rule, opts, choice, opts_stiff, stiff_mode, end_impulse=None):
    dim = C.shape[0]
    zero = jnp.zeros((), jnp.int32)
    if mu is None:
        return frictionless_path(C, v, rule), zero, zero, jnp.asarray(False)
    if choice == "closed_form" or (dim == 2 and choice != "ode"):
        return closed_form_path(C, v, mu, rule, end_impulse), zero, zero, jnp.asarray(False)
    vscale = safe_norm(v)
    slip0 = safe_norm(v[:-1])
    can_integrate = (slip0 > opts.stick_tol * vscale) & (mu > 0)
    if choice == "ode":
        C3, v3 = (C, v) if dim == 3 else _embed_planar(C, v)
        use = can_integrate
    else:
        C3, v3 = C, v
        eps = jnp.finfo(C.dtype).eps
        trace = C[0, 0] + C[1, 1] + C[2, 2]
        turning = turn_rate(C, v, mu) > 64 * eps * trace * vscale
        use = can_integrate & turning
    # A 3-D slip below the stick threshold is not integrated; its direction would still turn, so
    # the closed form must not hold it fixed for the whole collision: it starts from no slip (an
    # error of the order of the threshold, as the integrated path's closure).
    tiny = (~can_integrate) & (mu > 0) & (dim == 3)
    v_cf = jnp.where(tiny, v.at[:-1].set(0.0), v)
    cf = closed_form_path(C, v_cf, mu, rule)
    rule = rule._replace(kind=jnp.asarray(rule.kind, jnp.int32))  # the integrators take it as data
    # An ill-conditioned C makes the slip phase stiff (time scales 1 / eig(C)): explicit solvers then
    # need ~cond(C) steps. Above STIFF_CONDITION the implicit `stiff_solver` takes over. With concrete
    # data only the branch needed is built; traced (jit, vmap) both are, each zero-length on the rows
    # that do not need it.
    pick = lambda c, a, b: jax.tree_util.tree_map(lambda x, y: jnp.where(c, x, y), a, b)  # noqa: E731
    if choice == "angle":
        # The loop-free solve on every turning row (the others get a safe turning stand-in, so that
        # nothing they compute is NaN); the rows it flags as hard are integrated, gathered into
        # small blocks under vmap (`_gather`), so that the integration's loop runs over them only.
        C_safe = jnp.eye(3, dtype=C.dtype).at[0, 2].set(0.3).at[2, 0].set(0.3).at[0, 1].set(0.2)
        C_safe = C_safe.at[1, 0].set(0.2)
        v_safe = jnp.asarray([1.0, 0.3, -1.0], C.dtype)
        res = angle_path(
            jnp.where(use, C3, C_safe),
            jnp.where(use, v3, v_safe),
            jnp.where(use, mu, 0.5),
            rule,
            AngleOptions(),
        )
        ode_rows = use & res.hard
        op, steps, failed = _integrate_gathered(
            C3, v3, mu, rule, opts, opts_stiff, stiff_mode, ode_rows
        )
        op = pick(ode_rows, op, res.path)
        steps = jnp.where(ode_rows, steps, 0)
        failed = jnp.where(ode_rows, failed, 0)
        return pick(use, op, cf), steps, failed, ode_rows
    if opts.adjoint is None:
        # No diffrax adjoint asked for: the slip phase is differentiated in forward mode in every
        # mode, its Jacobian in the inputs being differentiated applied as a linear map (`_gather`,
        # without gathering: every row here integrates). Reverse mode transposes that map instead
        # of differentiating the integration backwards: no checkpoints of every step (measured:
        # 64 rows, `grad` in mu, 30 s of compile CPU instead of 58 s and 17 ms instead of 70 ms;
        # the gradient benchmark's loss in three parameters, 4.9x its forward instead of 9.3x),
        # and `jax.jvp` works wherever it is applied.
        op, steps, failed = _integrate_gathered(
            C3, v3, mu, rule, opts, opts_stiff, stiff_mode, use, chunk=None
        )
    else:
        op, steps, failed = _integrate(C3, v3, mu, rule, opts, opts_stiff, stiff_mode, use)
    if dim == 2:
        op = _project_planar(op)
    return pick(use, op, cf), jnp.where(use, steps, 0), jnp.where(use, failed, 0), use


def _is_stiff(C) -> Bool[Array, ""]:
    """Whether the slip phase of a contact with matrix `C` is stiff: `cond(C) > STIFF_CONDITION`."""
    eig = jnp.linalg.eigvalsh(jax.lax.stop_gradient(C))
    return eig[-1] > STIFF_CONDITION * jnp.abs(eig[0])


def _integrate(C, v, mu, rule, opts, opts_stiff, stiff_mode, active):
    """The slip phase integrated (`ode_path`) with the explicit solver, the stiff one, or (traced `C`,
    `stiff_mode == "both"`) each on the rows that need it."""
    if stiff_mode != "both":
        o = opts_stiff if stiff_mode == "stiff" else opts
        return ode_path(C, v, mu, rule, o, active=active)
    stiff = _is_stiff(C)
    op1, steps1, failed1 = ode_path(C, v, mu, rule, opts, active=active & ~stiff)
    op2, steps2, failed2 = ode_path(C, v, mu, rule, opts_stiff, active=active & stiff)
    op = jax.tree_util.tree_map(lambda a, b: jnp.where(stiff, b, a), op1, op2)
    return op, jnp.where(stiff, steps2, steps1), jnp.where(stiff, failed2, failed1)


def _integrate_gathered(C, v, mu, rule, opts, opts_stiff, stiff_mode, active, chunk=64):
    """`_integrate` on the `active` rows only: under `vmap` they are gathered into blocks of
    `chunk` rows (`_gather`; `chunk=None`: not gathered, every row in the batch's loop), and the
    derivatives are taken in forward mode (diffrax's `ForwardMode`) whichever mode the caller
    differentiates in. With `stiff_mode == "both"` the explicit and the stiff solver each get the
    rows that need them, gathered apart (a block of neither solver runs)."""
    if stiff_mode == "both":
        stiff = _is_stiff(C)
        a = _integrate_gathered(
            C, v, mu, rule, opts, opts_stiff, "explicit", active & ~stiff, chunk
        )
        b = _integrate_gathered(C, v, mu, rule, opts, opts_stiff, "stiff", active & stiff, chunk)
        return jax.tree_util.tree_map(lambda x, y: jnp.where(stiff, y, x), a, b)
    # The options' arrays (tolerances) travel as arguments: a custom_vmap function must not close
    # over the tracers of an enclosing jit.
    dyn, static = eqx.partition((opts, opts_stiff), eqx.is_array)

    def row(active, diff, nondiff, *, forward):
        C, v, mu, k = diff
        kind, dyn_row = nondiff
        o, o_stiff = eqx.combine(dyn_row, static)
        if forward:
            fwd = dfx.ForwardMode()
            none = lambda x: x is None  # noqa: E731  (the library's default adjoint is None)
            o = eqx.tree_at(lambda x: x.adjoint, o, fwd, is_leaf=none)
            if o_stiff is not None:
                o_stiff = eqx.tree_at(lambda x: x.adjoint, o_stiff, fwd, is_leaf=none)
        path, steps, failed = _integrate(
            C, v, mu, RuleSpec(kind, k), o, o_stiff, stiff_mode, active
        )
        out = (path.I1, path.I0, path.end, path.p_stick)
        return out, (path.can_stick, steps, failed)

    (I1, I0, end, p_stick), (can_stick, steps, failed) = gathered(row, chunk=chunk)(
        active, (C, v, mu, rule.k), (rule.kind, dyn)
    )
    return Path(I1, I0, end, p_stick, can_stick), steps, failed


def _embed_planar(C, v):
    """A planar contact as a 3-D one whose second tangent is decoupled (its slip never turns)."""
    C3 = jnp.zeros((3, 3), C.dtype)
    C3 = C3.at[0, 0].set(C[0, 0]).at[0, 2].set(C[0, 1]).at[2, 0].set(C[1, 0])
    C3 = C3.at[2, 2].set(C[1, 1]).at[1, 1].set(C[0, 0])
    v3 = jnp.stack([v[0], jnp.zeros((), v.dtype), v[1]])
    return C3, v3


def _project_planar(path: Path) -> Path:
    def pt(p):
        return p._replace(I=jnp.stack([p.I[0], p.I[2]]))

    return path._replace(I1=pt(path.I1), I0=pt(path.I0), end=pt(path.end))


def _assemble(C, v, mu, path: Path, steps, used_ode) -> Solution:
    dtype = C.dtype
    dim = C.shape[0]
    # In components, stacked only into the outputs: under vmap a stacked vector that feeds further
    # arithmetic is a concatenation XLA writes to memory between loops (issue 12).
    Ic = [path.end.I[i] for i in range(dim)]
    vpc = [v[i] + vdot(C[i], path.end.I) for i in range(dim)]
    I = jnp.stack(Ic)
    v_plus = jnp.stack(vpc)
    dT = 0.5 * vdot(v + v_plus, I)
    I1, I0, end = path.I1, path.I0, path.end
    p1, p0, p2 = I1.p, I0.p, end.p
    eps = jnp.finfo(dtype).eps
    stops = jnp.isfinite(path.p_stick) & (path.p_stick <= p2 * (1 + 8 * eps))
    p_stick = jnp.where(stops, path.p_stick, jnp.nan)
    stuck = stops & path.can_stick
    reversed_ = stops & (~path.can_stick) & (path.p_stick < p2)
    if mu is not None:
        reversed_ = reversed_ & (mu > 0)
    else:
        reversed_ = jnp.asarray(False)

    vn = v[-1]
    newton = safe_div(v_plus[-1], -vn, vn < 0, jnp.nan)
    poisson = safe_div(p2, p1, p1 > 0, jnp.nan) - 1.0
    W1 = I1.W
    r_s = safe_div(end.W - W1, -W1, W1 < 0, jnp.nan)
    stronge = jnp.sign(p2 - p1) * safe_sqrt(jnp.abs(r_s))
    E0 = vdot(v, I0.I) + 0.5 * vdot(I0.I, matvec(C, I0.I))  # Kelvin at I0 (2.5)
    r_i = safe_div(dT - E0, -E0, E0 < 0, jnp.nan)
    ivanov = jnp.sign(p2 - p0) * safe_sqrt(jnp.abs(r_i))
    stronge = jnp.where(jnp.isfinite(r_s), stronge, jnp.nan)
    ivanov = jnp.where(jnp.isfinite(r_i), ivanov, jnp.nan)

    return Solution(
        impulse=I,
        v_plus=v_plus,
        energy_change=dT,
        energy_change_integral=end.E,
        normal_work=end.W,
        p_compression=p1,
        p_min_energy=p0,
        p_end=p2,
        p_stick=p_stick,
        stuck=stuck,
        reversed=reversed_,
        coefficients=Coefficients(newton, poisson, stronge, ivanov),
        status=Status.successful,
        num_steps=jnp.asarray(steps, jnp.int32),
        used_ode=jnp.asarray(used_ode),
    )


def _mask(sol: Solution, v, code, stored: bool) -> Solution:
    """Invalid rows: every value NaN. No impact: the identity. (`code`: the row's flags,
    `row_code`; `stored`: as `cut_where`'s.)"""
    dtype = sol.energy_change.dtype
    nan = jnp.asarray(jnp.nan, dtype)
    zero = jnp.zeros((), dtype)
    invalid, no_impact = row_flags(code)
    bad = invalid | no_impact

    def scalar(x, at_rest):
        # the derivative of the select reads the row's flags from memory (`masked`)
        return masked(
            x, jnp.broadcast_to(jnp.asarray(at_rest, x.dtype), jnp.shape(x)), code, stored
        )

    dim = sol.impulse.shape[0]
    impulse = stack(*(scalar(sol.impulse[i], zero) for i in range(dim)))
    v_plus = jnp.stack([scalar(sol.v_plus[i], v[i]) for i in range(dim)])
    coeffs = jax.tree_util.tree_map(lambda x: scalar(x, nan), sol.coefficients)
    return Solution(
        impulse=impulse,
        v_plus=v_plus,
        energy_change=scalar(sol.energy_change, zero),
        energy_change_integral=scalar(sol.energy_change_integral, zero),
        normal_work=scalar(sol.normal_work, zero),
        p_compression=scalar(sol.p_compression, zero),
        p_min_energy=scalar(sol.p_min_energy, zero),
        p_end=scalar(sol.p_end, zero),
        p_stick=scalar(sol.p_stick, nan),
        stuck=sol.stuck & ~bad,
        reversed=sol.reversed & ~bad,
        coefficients=coeffs,
        status=sol.status,
        num_steps=sol.num_steps,
        used_ode=sol.used_ode & ~bad,
    )
