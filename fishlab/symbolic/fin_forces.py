"""SymPy derivation of the averaged fin forces, eq. (11)-(13), from the blade element.

The helpers behind ``notebooks/01_averaged_fin_forces.ipynb``. Everything is for one fin with
mirror sign ``sigma`` (-1 right, +1 left; docs/design.md, decision 2), in the reduced blade-element
model of docs/design.md, decision 3:

* the body is at rest, so a span element at distance ``r`` from the pivot moves through the
  water only because the fin rotates: its normal velocity is ``w(r) = -r gdot``;
* the water's normal force per unit span length is ``-(1/2) rho lambda D_p w|w|`` along the
  fin normal ``n = (sin g, -sigma cos g)``;
* the resultant acts at the pivot ``(0, sigma C_p)`` (eq. 13); the plant instead keeps the
  moment of the distributed load, ``int p(r) x dF`` (docs/design.md, decision 4).

Cycle averages are taken over one beat of eq. (9): each stroke is written in its own phase
``phi in [0, pi]`` (``phi = omega_s t`` with ``omega_p = pi (zeta + 1) / T_p`` in the power and
``omega_r = pi (zeta + 1) / (zeta T_p)`` in the recovery stroke) so that every integral is a
polynomial in ``cos phi``, ``sin phi`` (truncated forms) or reduces to
``int_0^pi sin^2 phi cos(a cos phi) dphi = pi J_1(a) / a`` (exact forms).

All symbolic results are cached (``functools.lru_cache``); expressions are SymPy objects in
the symbols of :data:`SYM`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import sympy as sp
from scipy.special import j1

from fishlab.params import FinBeat, RobotParams

__all__ = [
    "SYM",
    "FinSymbols",
    "fin_geometry",
    "ReducedLoad",
    "blade_element_load",
    "StrokeKinematics",
    "beat_angle",
    "stroke_kinematics",
    "truncate_trig",
    "integrate_trig_polynomial",
    "cycle_average",
    "stroke_integrands",
    "total_derivative_check",
    "inertial_reaction",
    "inertial_reaction_truncated_first",
    "printed_eq11",
    "printed_eq12",
    "printed_eq12_hydro",
    "printed_eq12_mp",
    "printed_eq13",
    "derived_averages",
    "AverageStages",
    "average_stages",
    "exact_averages",
    "bessel_identity_series",
    "span_moment_extra",
    "robot_values",
    "lambdified_averages",
    "averages_numeric",
    "truncation_error",
    "plant_sweep",
]


@dataclass(frozen=True)
class FinSymbols:
    """The SymPy symbols of the derivation (paper notation).

    ``g0, gA`` (rad), ``Tp`` (s), ``zeta``; ``rho`` (kg/m^3), ``lam`` (-), ``Dp, Sp, Cp`` (m),
    ``mp, m1, m2`` (kg), ``J3`` (kg m^2); ``t`` (s), ``phi`` (stroke phase, rad), ``r`` (span
    coordinate, m); ``g, gd, gdd``: the fin angle and its first two time derivatives as
    independent symbols; ``sigma``: mirror sign.
    """

    g0: sp.Symbol
    gA: sp.Symbol
    Tp: sp.Symbol
    zeta: sp.Symbol
    rho: sp.Symbol
    lam: sp.Symbol
    Dp: sp.Symbol
    Sp: sp.Symbol
    Cp: sp.Symbol
    mp: sp.Symbol
    m1: sp.Symbol
    m2: sp.Symbol
    J3: sp.Symbol
    t: sp.Symbol
    phi: sp.Symbol
    r: sp.Symbol
    g: sp.Symbol
    gd: sp.Symbol
    gdd: sp.Symbol
    sigma: sp.Symbol

    @classmethod
    def make(cls) -> FinSymbols:
        """Create the symbols with the assumptions the derivation relies on."""
        pos = {
            name: sp.Symbol(tex, positive=True)
            for name, tex in (
                ("g0", "gamma_0"), ("gA", "gamma_A"), ("Tp", "T_p"), ("zeta", "zeta"),
                ("rho", "rho"), ("lam", "lambda"), ("Dp", "D_p"), ("Sp", "S_p"), ("Cp", "C_p"),
                ("mp", "m_p"), ("m1", "m_1"), ("m2", "m_2"), ("J3", "J_3"), ("r", "r"),
            )
        }  # fmt: skip
        return cls(
            **pos,
            t=sp.Symbol("t", real=True),
            phi=sp.Symbol("phi", real=True),
            g=sp.Symbol("gamma", real=True),
            gd=sp.Symbol(r"\dot{\gamma}", real=True),
            gdd=sp.Symbol(r"\ddot{\gamma}", real=True),
            sigma=sp.Symbol("sigma", real=True),
        )


#: The symbols used by every function of this module.
SYM = FinSymbols.make()
_SIDES = {"right": -1, "left": 1}
_ABS = sp.Symbol("abs_gdot", positive=True)


def _sigma(side: str) -> int:
    if side not in _SIDES:
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    return _SIDES[side]


def fin_geometry(side: str = "right"):
    """Span point ``p(r)``, unit span direction ``e`` and normal ``n`` of a fin (decision 2).

    ``p(r) = (0, sigma C_p) + r (cos g, sigma sin g)``, ``n = (sin g, -sigma cos g)``; all in the
    body frame (x forward, y left), as 2-vectors (``sympy.Matrix``) in the symbols ``g, r``.
    """
    s = SYM
    sig = _sigma(side)
    e = sp.Matrix([sp.cos(s.g), sig * sp.sin(s.g)])
    p = sp.Matrix([0, sig * s.Cp]) + s.r * e
    n = sp.Matrix([sp.sin(s.g), -sig * sp.cos(s.g)])
    return p, e, n


def _cross2(a, b):
    return a[0] * b[1] - a[1] * b[0]


@dataclass(frozen=True)
class ReducedLoad:
    """One fin's reduced blade-element load on the body (N, N, N m) in ``g, gd``.

    ``tau_pivot``: moment of the resultant taken at the pivot (the convention of eq. 13);
    ``tau_span``: moment of the load distributed along the span (the plant's).
    """

    fx: sp.Expr
    fy: sp.Expr
    tau_pivot: sp.Expr
    tau_span: sp.Expr


@functools.cache
def blade_element_load(side: str = "right") -> ReducedLoad:
    """Integrate the reduced blade element over the span (docs/design.md, decision 3).

    Normal velocity ``w(r) = -r gd`` (body at rest), force per span length
    ``dF/dr = -(1/2) rho lambda D_p w|w| n``; returns the resultant and both moments.
    """
    s = SYM
    p, _, n = fin_geometry(side)
    w = -s.r * s.gd
    dF = -sp.Rational(1, 2) * s.rho * s.lam * s.Dp * w * sp.Abs(w) * n  # per unit span length

    def span_integral(density):
        # |gd| does not depend on r: integrate with it as a positive symbol (no Piecewise)
        return sp.integrate(density.subs(sp.Abs(s.gd), _ABS), (s.r, 0, s.Sp)).subs(_ABS, sp.Abs(s.gd))

    F = dF.applyfunc(span_integral)
    pivot = p.subs(s.r, 0)
    tau_pivot = _cross2(pivot, F)
    tau_span = sp.trigsimp(span_integral(_cross2(p, dF)))
    # factor, not simplify: simplify would rewrite gd*|gd| as a Piecewise in the sign of gd
    return ReducedLoad(*(sp.factor(e) for e in (F[0], F[1], tau_pivot, tau_span)))


def beat_angle():
    """Eq. (9) as a SymPy ``Piecewise`` in ``t`` over one period ``0 <= t <= T_p``."""
    s = SYM
    t1 = s.Tp / (s.zeta + 1)
    return sp.Piecewise(
        (s.g0 - s.gA * sp.cos(sp.pi * (s.zeta + 1) / s.Tp * s.t), s.t <= t1),
        (s.g0 + s.gA * sp.cos(sp.pi * (s.zeta + 1) / (s.zeta * s.Tp) * (s.t - t1)), True),
    )


@dataclass(frozen=True)
class StrokeKinematics:
    """One stroke of eq. (9) in its phase ``phi in [0, pi]``.

    ``omega``: ``d phi / dt`` (rad/s); ``gamma, gdot, gddot``: angle (rad), rate (rad/s) and
    acceleration (rad/s^2) as functions of ``phi``; ``sign``: the sign of ``gdot`` on the stroke.
    """

    omega: sp.Expr
    gamma: sp.Expr
    gdot: sp.Expr
    gddot: sp.Expr
    sign: int


@functools.cache
def stroke_kinematics(stroke: str) -> StrokeKinematics:
    """Power (``"power"``) or recovery (``"recovery"``) stroke of eq. (9), differentiated in t."""
    s = SYM
    if stroke == "power":
        omega, branch, sign = sp.pi * (s.zeta + 1) / s.Tp, 0, 1
        t_of_phi = s.phi / omega
    elif stroke == "recovery":
        omega, branch, sign = sp.pi * (s.zeta + 1) / (s.zeta * s.Tp), 1, -1
        t_of_phi = s.Tp / (s.zeta + 1) + s.phi / omega
    else:
        raise ValueError(f"stroke must be 'power' or 'recovery', got {stroke!r}")
    gamma_t = beat_angle().args[branch][0]
    derivs = [sp.diff(gamma_t, s.t, k).subs(s.t, t_of_phi) for k in range(3)]
    return StrokeKinematics(omega, *(sp.simplify(d) for d in derivs), sign)


def truncate_trig(expr, sin_order: int = 3, cos_order: int = 2):
    """Replace ``sin(g)`` and ``cos(g)`` by their Maclaurin polynomials of the given orders.

    The paper's truncation for (11)-(13) is ``sin`` to third and ``cos`` to second order.
    """
    g = SYM.g
    sin_poly = sp.series(sp.sin(g), g, 0, sin_order + 1).removeO()
    cos_poly = sp.series(sp.cos(g), g, 0, cos_order + 1).removeO()
    return expr.subs({sp.sin(g): sin_poly, sp.cos(g): cos_poly})


def stroke_integrands(expr, truncate: bool, orders: tuple[int, int] = (3, 2)):
    """The per-stroke integrands of the cycle average of ``expr(g, gd, gdd)``.

    Returns ``{stroke: integrand(phi)}`` such that the average over one beat is
    ``(1/T_p) * sum_s int_0^pi integrand_s dphi`` (the ``dt = dphi / omega_s`` is included).
    ``Abs(gd)`` is resolved with the stroke's sign of ``gdot``; ``truncate`` expands ``sin`` and
    ``cos`` to ``orders = (sin_order, cos_order)`` first.
    """
    s = SYM
    out = {}
    for stroke in ("power", "recovery"):
        k = stroke_kinematics(stroke)
        e = expr.subs(sp.Abs(s.gd), k.sign * s.gd)
        if truncate:
            e = truncate_trig(e, *orders)
        e = e.subs({s.gdd: k.gddot, s.gd: k.gdot}).subs(s.g, k.gamma)
        out[stroke] = e / k.omega
    return out


_C, _S = sp.symbols("C_dummy S_dummy")


def _exact_phase_integral(integrand):
    """``int_0^pi integrand dphi`` for ``sin^2(phi) * (A cos(gA cos phi) + B sin(gA cos phi))``.

    Uses ``int_0^pi sin^2 phi cos(a cos phi) dphi = pi J_1(a)/a`` and that
    ``sin^2 phi sin(a cos phi)`` is odd about ``phi = pi/2`` (integral zero).
    """
    s = SYM
    u = s.gA * sp.cos(s.phi)
    e = sp.expand(sp.expand_trig(sp.expand(integrand)))
    e = e.subs({sp.cos(u): _C, sp.sin(u): _S})
    e = sp.expand(e)
    cC, cS = e.coeff(_C), e.coeff(_S)
    rest = sp.simplify(e - cC * _C - cS * _S)
    if rest != 0:
        raise ValueError(f"integrand is not of the form sin^2 (A cos(u) + B sin(u)): remainder {rest}")
    a_coef = sp.simplify(cC / sp.sin(s.phi) ** 2)
    if a_coef.has(s.phi) or sp.simplify(cS / sp.sin(s.phi) ** 2).has(s.phi):
        raise ValueError("integrand coefficients must be constant multiples of sin(phi)^2")
    return a_coef * sp.pi * sp.besselj(1, s.gA) / s.gA


def integrate_trig_polynomial(expr):
    """``int_0^pi expr dphi`` for a polynomial in ``cos(phi)``, ``sin(phi)`` (exact, fast).

    Term by term: ``int_0^pi cos^a sin^b dphi`` is 0 for odd ``a`` and the Beta function
    ``B((a+1)/2, (b+1)/2)`` for even ``a`` (checked against ``sympy.integrate`` in the tests).
    """
    phi = SYM.phi
    c, s_ = sp.cos(phi), sp.sin(phi)
    try:
        poly = sp.Poly(sp.expand(expr), c, s_)
    except sp.PolynomialError:
        poly = None
    if poly is None or any(g.has(phi) for g in poly.coeffs()):
        raise ValueError(f"integrate_trig_polynomial: not a polynomial in cos(phi), sin(phi): {expr}")
    total = 0
    for (a, b), coef in poly.terms():
        if a % 2 == 0:
            total += (
                coef
                * sp.gamma(sp.Rational(a + 1, 2))
                * sp.gamma(sp.Rational(b + 1, 2))
                / sp.gamma(sp.Rational(a + b + 2, 2))
            )
    return sp.expand(total)


def cycle_average(expr, truncate: bool = False, orders: tuple[int, int] = (3, 2)):
    """Cycle average over one beat of eq. (9) of ``expr(g, gd, gdd, |gd|)``.

    ``truncate=True``: ``sin(g)``, ``cos(g)`` expanded to 3rd and 2nd order first (the paper's
    truncation), the stroke integrals done term by term (:func:`integrate_trig_polynomial`).
    ``truncate=False``: the exact average for integrands ``gd|gd| * (sin g or cos g)`` (Bessel ``J_1`` form).
    """
    s = SYM
    total = 0
    for integrand in stroke_integrands(expr, truncate, orders).values():
        if truncate:
            total += integrate_trig_polynomial(integrand)
        else:
            total += _exact_phase_integral(integrand)
    return sp.factor(sp.together(total / s.Tp))


def total_derivative_check(component):
    """Show that the exact cycle average of ``component(g, gd, gdd)`` is zero.

    ``component`` must be ``d^2/dt^2 f(g)`` for some ``f`` (an inertial reaction). For each
    stroke this returns ``(F, residual, boundary)``: ``F(phi) = d f / dt = f'(g) gd`` is an
    antiderivative of the stroke integrand ``component / omega`` (``residual = dF/dphi -
    integrand``, simplified, is 0) and ``boundary = F(pi) - F(0)`` (zero: ``gdot`` vanishes at
    both stroke ends).
    """
    s = SYM
    out = {}
    for stroke, integrand in stroke_integrands(component, truncate=False).items():
        k = stroke_kinematics(stroke)
        # f(g) with d^2 f/dt^2 = component: recover f' (g) from the gd^2-free part f'(g) gdd
        f_prime = sp.diff(component, s.gdd)
        F = (f_prime * s.gd).subs(s.gd, k.gdot).subs(s.g, k.gamma)
        residual = sp.simplify(sp.diff(F, s.phi) - integrand)
        boundary = sp.simplify(F.subs(s.phi, sp.pi) - F.subs(s.phi, 0))
        out[stroke] = (F, residual, boundary)
    return out


def _second_time_derivative(f_of_g):
    """``d^2/dt^2 f(g(t))`` in the symbols ``g, gd, gdd`` (chain rule)."""
    s = SYM
    gt = sp.Function("gamma_t")(s.t)
    e = sp.diff(f_of_g.subs(s.g, gt), s.t, 2)
    return e.subs(sp.Derivative(gt, (s.t, 2)), s.gdd).subs(sp.Derivative(gt, s.t), s.gd).subs(gt, s.g)


@functools.cache
def inertial_reaction(side: str = "right"):
    """The fin's inertial reaction on the body, ``-m_p d^2/dt^2 p(S_p/2)`` (N), as a 2-vector.

    For the right fin this is ``-m_p (S_p/2) d^2/dt^2 (cos g, -sin g)`` (docs/design.md, decision 3);
    in ``g, gd, gdd``: the chain rule gives ``cos g gdd - sin g gd^2`` in the y component.
    """
    s = SYM
    p, _, _ = fin_geometry(side)
    centre = p.subs(s.r, s.Sp / 2)
    return centre.applyfunc(lambda c: sp.expand(-s.mp * _second_time_derivative(c)))


@functools.cache
def inertial_reaction_truncated_first(side: str = "right"):
    """The inertial reaction with ``sin``/``cos`` truncated (3rd/2nd order) *before* the time
    derivative: ``-m_p d^2/dt^2`` of the truncated centre of mass (a 2-vector in ``g, gd, gdd``)."""
    s = SYM
    p, _, _ = fin_geometry(side)
    centre = truncate_trig(p.subs(s.r, s.Sp / 2))
    return centre.applyfunc(lambda c: sp.expand(-s.mp * _second_time_derivative(c)))


# --- the paper's printed forms, typed in from the text (accelerations) ---------------------
def printed_eq11():
    """Eq. (11) as printed: right-fin averaged surge force divided by ``m1`` (m/s^2)."""
    s = SYM
    return (
        s.Dp * s.lam * s.Sp**3 * sp.pi**2 * s.rho * s.g0 * s.gA**2
        * (-4 * s.g0**2 - 3 * (-8 + s.gA**2)) * (-1 + s.zeta**2)
        / (288 * s.m1 * s.zeta * s.Tp**2)
    )  # fmt: skip


def printed_eq12():
    """Eq. (12) as printed: right-fin averaged sway force divided by ``m2`` (m/s^2)."""
    s = SYM
    return (
        -(s.gA**2) * s.Sp * sp.pi**2 / (96 * s.m2 * s.Tp**2 * s.zeta)
        * (
            4 * s.Dp * s.g0**2 * s.lam * s.Sp**2 * s.rho * (-1 + s.zeta**2)
            + s.Dp * (-8 + s.gA**2) * s.lam * s.Sp**2 * s.rho * (-1 + s.zeta**2)
            - 4 * s.g0**3 * s.mp * (1 + s.zeta) ** 2
            - 3 * s.g0 * s.gA**2 * s.mp * (1 + s.zeta) ** 2
        )
    )  # fmt: skip


def printed_eq12_hydro():
    """The part of printed (12) without ``m_p`` (m/s^2)."""
    return printed_eq12().subs(SYM.mp, 0)


def printed_eq12_mp():
    """The ``m_p`` part of printed (12) (m/s^2)."""
    return sp.expand(printed_eq12() - printed_eq12_hydro())


def printed_eq13():
    """Eq. (13) as printed: right-fin averaged yaw moment divided by ``J3`` (rad/s^2)."""
    s = SYM
    return (
        s.Cp * s.Dp * s.lam * s.Sp**3 * sp.pi**2 * s.rho * s.g0 * s.gA**2
        * (-4 * s.g0**2 - 3 * (-8 + s.gA**2)) * (-1 + s.zeta**2)
        / (288 * s.J3 * s.zeta * s.Tp**2)
    )  # fmt: skip


# --- derived averages ------------------------------------------------------------------------
@functools.cache
def derived_averages(side: str = "right", with_inertia: bool = True):
    """(11)-(13) derived: truncated cycle averages, as accelerations ``(fx/m1, fy/m2, tau/J3)``.

    Hydrodynamic part: the reduced blade element (pivot moment); ``with_inertia`` adds the
    truncated average of the fin's inertial reaction (whose x part and moment are zero at
    this order, see the notebook) to the force components.
    """
    s = SYM
    load = blade_element_load(side)
    fx, fy, tau = (cycle_average(e, truncate=True) for e in (load.fx, load.fy, load.tau_pivot))
    if with_inertia:
        inert = inertial_reaction(side)
        fx += cycle_average(inert[0], truncate=True)
        fy += cycle_average(inert[1], truncate=True)
    return sp.factor(fx / s.m1), sp.factor(fy / s.m2), sp.factor(tau / s.J3)


@dataclass(frozen=True)
class AverageStages:
    """The derivation of one averaged component, stage by stage (for display and checks).

    ``load``: the reduced blade-element load component in ``g, gd`` (N or N m);
    ``truncated``: the same with ``sin``/``cos`` replaced by their truncations (3rd / 2nd order);
    ``integrands``: per stroke, the integrand in the stroke phase ``phi`` with ``dt = dphi/omega_s``;
    ``stroke_averages``: per stroke, ``(1/T_p) int_0^pi integrand dphi``;
    ``average``: their sum (N or N m); ``inertial``: the truncated average of the fin's inertial
    reaction added to a force component (0 for the moment); ``final``: ``(average + inertial)``
    divided by ``m1``, ``m2`` or ``J3`` (m/s^2 or rad/s^2), the form of (11)-(13).
    """

    component: str
    load: sp.Expr
    truncated: sp.Expr
    integrands: dict
    stroke_averages: dict
    average: sp.Expr
    inertial: sp.Expr
    final: sp.Expr


@functools.cache
def average_stages(component: str = "fx", side: str = "right", with_inertia: bool = True) -> AverageStages:
    """The stages from the blade element to (11) (``"fx"``), (12) (``"fy"``) or (13) (``"tau"``).

    ``final`` equals the corresponding entry of :func:`derived_averages` (asserted in the tests).
    """
    s = SYM
    names = {"fx": (0, s.m1), "fy": (1, s.m2), "tau": (2, s.J3)}
    if component not in names:
        raise ValueError(f"component must be 'fx', 'fy' or 'tau', got {component!r}")
    index, mass = names[component]
    load = blade_element_load(side)
    expr = (load.fx, load.fy, load.tau_pivot)[index]
    integrands = stroke_integrands(expr, truncate=True)
    stroke_averages = {k: sp.factor(integrate_trig_polynomial(v) / s.Tp) for k, v in integrands.items()}
    average = sp.factor(sp.together(sum(stroke_averages.values())))
    inertial = sp.Integer(0)
    if with_inertia and index < 2:
        inertial = cycle_average(inertial_reaction(side)[index], truncate=True)
    return AverageStages(
        component=component,
        load=expr,
        truncated=truncate_trig(expr),
        integrands={k: sp.factor(v) for k, v in integrands.items()},
        stroke_averages=stroke_averages,
        average=average,
        inertial=inertial,
        final=sp.factor((average + inertial) / mass),
    )


@functools.cache
def exact_averages(side: str = "right"):
    """Untruncated cycle averages of the reduced blade element, ``(fx/m1, fy/m2, tau/J3)``.

    Bessel form: ``(1/6) rho lambda D_p S_p^3 pi^2 gA J1(gA) (zeta^2 - 1)/(zeta T_p^2)
    (sin g0, -sigma cos g0)`` divided by ``m1, m2``, and ``tau = -sigma C_p fx``. The inertial
    reaction's exact average is zero (:func:`total_derivative_check`).
    """
    s = SYM
    load = blade_element_load(side)
    fx, fy, tau = (cycle_average(e, truncate=False) for e in (load.fx, load.fy, load.tau_pivot))
    return fx / s.m1, fy / s.m2, tau / s.J3


def bessel_identity_series(order: int = 12):
    """Series check of ``int_0^pi sin^2 phi cos(a cos phi) dphi = pi J1(a)/a`` to ``a**order``.

    Returns ``(lhs_series, rhs_series)``: the left side integrated term by term from the
    Maclaurin series of ``cos``, and the series of the right side.
    """
    s = SYM
    a = s.gA
    cos_series = sp.series(sp.cos(a * sp.cos(s.phi)), a, 0, order + 1).removeO()
    lhs = sp.integrate(sp.expand(sp.sin(s.phi) ** 2 * cos_series), (s.phi, 0, sp.pi))
    rhs = sp.series(sp.pi * sp.besselj(1, a) / a, a, 0, order + 1).removeO()
    return sp.expand(lhs), sp.expand(rhs)


@functools.cache
def span_moment_extra(side: str = "right"):
    """Moment of the span-distributed load minus the pivot moment, and its cycle average.

    Returns ``(instantaneous, average)`` in N m: ``-sigma (1/8) rho lambda D_p S_p^4 gd|gd|`` and
    its exact average ``-sigma rho lambda D_p S_p^4 pi^2 gA^2 (zeta^2 - 1) / (16 zeta T_p^2)``.
    """
    s = SYM
    load = blade_element_load(side)
    extra = sp.simplify(load.tau_span - load.tau_pivot)
    total = sum(integrate_trig_polynomial(e) for e in stroke_integrands(extra, False).values())
    return extra, sp.factor(sp.together(total / s.Tp))


# --- numerical evaluation --------------------------------------------------------------------
def robot_values(robot: RobotParams) -> dict:
    """Substitution map from the physical symbols of :data:`SYM` to ``robot``'s values (SI)."""
    s = SYM
    return {
        s.rho: robot.water_density, s.lam: robot.normal_force_coef, s.Dp: robot.fin_chord,
        s.Sp: robot.fin_span, s.Cp: robot.fin_offset, s.mp: robot.fin_effective_mass,
        s.m1: robot.m1, s.m2: robot.m2, s.J3: robot.J3,
    }  # fmt: skip


_PHYSICAL = ("rho", "lam", "Dp", "Sp", "Cp", "mp", "m1", "m2", "J3")


_KINDS = ("truncated", "hydro", "exact")


def _kind(exact) -> str:
    if exact in _KINDS:
        return exact
    if isinstance(exact, bool):
        return "exact" if exact else "truncated"
    raise ValueError(f"exact must be a bool or one of {_KINDS}, got {exact!r}")


@functools.cache
def lambdified_averages(kind: str, side: str = "right"):
    """NumPy functions of the derived averages: ``f(g0, gA, Tp, zeta, *physical)`` -> 3-tuple.

    ``kind``: ``"truncated"`` (derived (11)-(13) with the ``m_p`` term), ``"hydro"`` (without
    it) or ``"exact"`` (Bessel form). ``physical`` in the order rho, lam, Dp, Sp, Cp, mp, m1,
    m2, J3 (see :func:`averages_numeric`).
    """
    s = SYM
    if kind == "exact":
        exprs = exact_averages(side)
    else:
        exprs = derived_averages(side, with_inertia=kind == "truncated")
    args = [s.g0, s.gA, s.Tp, s.zeta, *(getattr(s, n) for n in _PHYSICAL)]
    return sp.lambdify(args, list(exprs), modules=[{"besselj": lambda n, x: j1(x)}, "numpy"])


def averages_numeric(gamma0, gammaA, period, zeta, robot: RobotParams, exact=False, side="right"):
    """Evaluate the derived (11)-(13) (``exact=False``) or the exact averages for arrays.

    Angles in rad, ``period`` in s; ``exact`` may also be ``"hydro"`` (truncated, no ``m_p``
    term). Returns ``(fx, fy, tau)`` arrays in m/s^2, m/s^2, rad/s^2.
    """
    kind = _kind(exact)
    arrays = [np.asarray(a, dtype=float) for a in (gamma0, gammaA, period, zeta)]
    if not all(np.all(np.isfinite(a)) for a in arrays):
        raise ValueError("averages_numeric: fin parameters must be finite")
    if np.any(arrays[2] <= 0) or np.any(arrays[3] <= 0):
        raise ValueError("averages_numeric: period and zeta must be > 0")
    if kind == "exact" and np.any(arrays[1] <= 0):
        raise ValueError("averages_numeric: the J1(gA)/gA form needs gammaA > 0")
    values = robot_values(robot)
    phys = [values[getattr(SYM, n)] for n in _PHYSICAL]
    out = lambdified_averages(kind, side)(*arrays, *phys)
    shape = np.broadcast_shapes(*(a.shape for a in arrays))
    return tuple(np.broadcast_to(np.asarray(o, dtype=float), shape) for o in out)


def truncation_error(gamma0, gammaA, robot: RobotParams, zeta=None, period=1.0, tiny=1e-9) -> dict:
    """Truncation error of the printed (11)-(13) against the exact averages (arrays, rad).

    Returns ``{"x", "y", "y_plain"}``:

    * ``"x"``: ``(11)/exact - 1``, also the error of (13) (same factor); finite everywhere;
    * ``"y"``: ``((12) - exact f_y) / |exact (f_x, f_y)|`` (forces in N): the sway error relative
      to the fin's exact mean force magnitude;
    * ``"y_plain"``: ``(12)/exact - 1``, which diverges at ``gamma0 = 90 deg`` where the exact
      ``f_y`` (``~ cos gamma0``) vanishes but the truncated one (``~ 1 - gamma0^2/2 - ...``) does not.

    With ``zeta=None`` the ``m_p`` term is left out (the hydrodynamic part, independent of
    ``zeta`` and ``period``); with a ``zeta`` (!= 1) the full printed (12) at that ``zeta`` and
    ``period`` (s). Angles are clamped to ``>= tiny`` so the removable 0/0 at ``gA = 0`` and
    ``g0 = 0`` evaluates to its limit.
    """
    g0 = np.maximum(np.asarray(gamma0, dtype=float), tiny)
    gA = np.maximum(np.asarray(gammaA, dtype=float), tiny)
    kind = "hydro" if zeta is None else "truncated"
    zeta = 2.0 if zeta is None else zeta  # hydro parts all carry (zeta^2 - 1)/zeta: any zeta != 1
    if np.any(np.isclose(np.asarray(zeta, dtype=float), 1.0)):
        raise ValueError("truncation_error: the exact averages vanish at zeta = 1")
    trunc = averages_numeric(g0, gA, period, zeta, robot, exact=kind)
    exact = averages_numeric(g0, gA, period, zeta, robot, exact=True)
    magnitude = np.hypot(exact[0] * robot.m1, exact[1] * robot.m2)
    with np.errstate(divide="ignore", invalid="ignore"):
        plain_y = trunc[1] / exact[1] - 1.0
    return {
        "x": trunc[0] / exact[0] - 1.0,
        "y": (trunc[1] - exact[1]) * robot.m2 / magnitude,
        "y_plain": plain_y,
    }


def plant_sweep(robot: RobotParams, beat: FinBeat, velocities) -> dict:
    """The right fin's plant cycle average vs (11)-(13) along a list of body velocities.

    Both fins beat with ``beat``; ``velocities`` is an ``(n, 3)`` array of ``(v_cx, v_cy,
    omega_z)`` (m/s, m/s, rad/s) held fixed over the beat (:func:`fishlab.model.plant_cycle_average`).
    Returns ``{"plant", "averaged", "exact"}`` arrays ``(n, 3)`` of ``(fx/m1, fy/m2, tau/J3)``;
    the last two do not depend on the velocity.
    """
    from fishlab.fins import averaged_fin_forces
    from fishlab.model import BeatPair, plant_cycle_average

    vel = np.asarray(velocities, dtype=float)
    if vel.ndim != 2 or vel.shape[1] != 3 or not np.all(np.isfinite(vel)):
        raise ValueError("plant_sweep: velocities must be a finite (n, 3) array")
    pair = BeatPair(beat, beat)
    plant = np.array([plant_cycle_average(robot, pair, v)[0] for v in vel])
    ones = np.ones((len(vel), 1))
    return {
        "plant": plant,
        "averaged": ones * np.array(averaged_fin_forces(beat, robot, "right", exact=False)),
        "exact": ones * np.array(averaged_fin_forces(beat, robot, "right", exact=True)),
    }
