"""SymPy derivation of the backstepping controller (section III, eq. 14-38), used by notebook 04.

:func:`error_model` derives (16)-(18) from (14)-(15) and the kinematics (7).
:func:`derive` builds the auxiliary system (23), the modified errors and virtual inputs (24)-(31),
the Lyapunov functions (24), (33), and solves ``dZbar_i/dt = -K_i Zbar_i`` for the nominal inputs,
which is what makes ``dV2/dt`` equal (35); it also holds the printed Gamma (37a)-(37c) and the
terms docs/design.md says (37a), (37b) miss, so the notebook can compare them.

Time derivatives along trajectories are taken with :func:`total_derivative` (chain rule with the
rates of (18), (22) and (23)); ``f1, f2, f3`` are plain symbols (their derivatives never appear).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import sympy as sp

__all__ = [
    "Derivation", "ErrorModel", "error_model", "derive", "total_derivative", "nominal_inputs_function",
    "compact_missing_terms", "nominal_inputs_discrepancy", "DerivationStages", "derivation_stages",
]


@dataclass(frozen=True)
class ErrorModel:
    """Eq. (14)-(18): ``e`` (14) in terms of time functions, its derivative ``de_dt`` after
    substituting the kinematics, the matrix form ``eq16`` and the printed ``eq18`` (first three
    rows), all as 3x1 matrices, plus the substitutions used."""

    e: sp.Matrix
    de_dt: sp.Matrix
    eq16: sp.Matrix
    eq18: sp.Matrix
    t: sp.Symbol


def error_model() -> ErrorModel:
    """Derive (16)-(18) from (14)-(15) with the kinematics of (7) for robot and reference robot.

    The reference robot moves with body velocities ``(u_r, v_r, omega_r)``; (18) is written with
    ``u_r = V_r cos(psibar_r)``, ``v_r = V_r sin(psibar_r)`` (the four-quadrant angle, erratum).
    """
    t = sp.Symbol("t", real=True)
    X, Y, psi, Xr, Yr, psir = (sp.Function(n, real=True)(t) for n in ("X", "Y", "psi", "X_r", "Y_r", "psi_r"))
    vx, vy, wz, Vr, pbr, wr = sp.symbols("v_cx v_cy omega_z V_r psibar_r omega_r", real=True)
    ur, vr = Vr * sp.cos(pbr), Vr * sp.sin(pbr)
    R = sp.Matrix([[sp.cos(psi), sp.sin(psi), 0], [-sp.sin(psi), sp.cos(psi), 0], [0, 0, 1]])  # (15)
    F, T = sp.Matrix([X, Y, psi]), sp.Matrix([Xr, Yr, psir])
    e = R * (F - T)  # (14)
    kin = {
        X.diff(t): vx * sp.cos(psi) - vy * sp.sin(psi), Y.diff(t): vx * sp.sin(psi) + vy * sp.cos(psi),
        psi.diff(t): wz, Xr.diff(t): ur * sp.cos(psir) - vr * sp.sin(psir),
        Yr.diff(t): ur * sp.sin(psir) + vr * sp.cos(psir), psir.diff(t): wr,
    }  # fmt: skip  (7) for both robots
    de = e.diff(t).subs(kin)
    S = sp.Matrix([[0, wz, 0], [-wz, 0, 0], [0, 0, 0]])  # (17)
    eq16 = (S * R * (F - T) + R * (F.diff(t) - T.diff(t))).subs(kin)
    Xe, Ye, pe = e[0], e[1], psi - psir
    eq18 = sp.Matrix([vx - Vr * sp.cos(pe - pbr) + wz * Ye, vy + Vr * sp.sin(pe - pbr) - wz * Xe, wz - wr])
    return ErrorModel(e=e, de_dt=de, eq16=eq16, eq18=eq18, t=t)


def total_derivative(expr, rates: dict) -> sp.Expr:
    """``d expr / dt`` along trajectories: ``sum(d expr/d s * rates[s])`` over the state symbols."""
    return sp.expand(sum(sp.diff(expr, s) * r for s, r in rates.items()))


@dataclass(frozen=True)
class Derivation:
    """Symbols and expressions of eq. (23)-(38). ``sym`` maps names to SymPy symbols; every other
    field is an expression (or a 3-tuple of them) in those symbols."""

    sym: dict
    rates: dict
    modified: tuple  # (Xbar_e, Ybar_e, psibar_e), eq. (24)
    alpha_d: tuple  # eq. (29)-(31)
    Z: tuple  # eq. (26)-(28)
    V1: sp.Expr  # eq. (24)
    V2: sp.Expr  # eq. (33)
    dV1: sp.Expr
    eq25: sp.Expr
    eq32: sp.Expr
    eq35: sp.Expr
    v: tuple  # derived nominal inputs (36)
    gamma: tuple  # derived Gamma
    gamma_printed: tuple  # (37a)-(37c) as printed
    missing_design: tuple  # what docs/design.md says (37a), (37b) miss (third entry 0)

    def dV2(self, v) -> sp.Expr:
        """``dV2/dt`` with nominal inputs ``v`` (3 expressions) and the realised ``u`` symbolic."""
        s = self.sym
        sub = {s["v1"]: v[0], s["v2"]: v[1], s["v3"]: v[2]}
        return sp.expand(total_derivative(self.V2, self.rates).subs(sub))

    def inputs_from_gamma(self, gamma) -> tuple:
        """``v = M^{-1} Gamma`` with ``M = [[1, 0, Y_e], [0, 1, -X_e], [0, 0, 1]]``, eq. (36)."""
        return tuple(sp.expand(a) for a in self.matrix.inv() * sp.Matrix(gamma))

    @property
    def matrix(self) -> sp.Matrix:
        """The matrix of eq. (36)."""
        s = self.sym
        return sp.Matrix([[1, 0, s["Y_e"]], [0, 1, -s["X_e"]], [0, 0, 1]])


@lru_cache(maxsize=1)
def derive() -> Derivation:
    """Derive (23)-(38) symbolically and solve ``dZbar_i/dt = -K_i Zbar_i`` for ``v``."""
    names = (
        "X_e Y_e psi_e v_cx v_cy omega_z lambda_1:7 V_r dV_r psibar_r dpsibar_r omega_r domega_r "
        "u1:4 v1:4 f1:4 K_Xe K_Ye K_psie K1:4 zeta_1:7"
    )
    flat = sp.symbols(names, real=True)
    sym = {str(a): a for a in flat}
    g = sym.__getitem__
    Xe, Ye, pe, vx, vy, wz = (g(n) for n in ("X_e", "Y_e", "psi_e", "v_cx", "v_cy", "omega_z"))
    l1, l2, l3, l4, l5, l6 = (g(f"lambda_{i}") for i in range(1, 7))
    z1, z2, z3, z4, z5, z6 = (g(f"zeta_{i}") for i in range(1, 7))
    Vr, dVr, pbr, dpbr, wr, dwr = (g(n) for n in "V_r dV_r psibar_r dpsibar_r omega_r domega_r".split())
    u1, u2, u3, v1, v2, v3, f1, f2, f3 = (g(n) for n in "u1 u2 u3 v1 v2 v3 f1 f2 f3".split())
    KX, KY, KP, K1, K2, K3 = (g(n) for n in ("K_Xe", "K_Ye", "K_psie", "K1", "K2", "K3"))
    c, s = sp.cos(pe - pbr), sp.sin(pe - pbr)
    rates = {
        Xe: vx - Vr * c + wz * Ye, Ye: vy + Vr * s - wz * Xe, pe: wz - wr,  # (18)
        vx: f1 + u1, vy: f2 + u2, wz: f3 + u3,  # (22)
        l1: -z1 * l1 + l2, l2: -z2 * l2 + (u1 - v1) + Ye * (u3 - v3),  # (23)
        l3: -z3 * l3 + l4, l4: -z4 * l4 + (u2 - v2) - Xe * (u3 - v3),
        l5: -z5 * l5 + l6, l6: -z6 * l6 + (u3 - v3),
        Vr: dVr, pbr: dpbr, wr: dwr,
    }  # fmt: skip
    Xb, Yb, Pb = Xe - l1, Ye - l3, pe - l5  # (24)
    V1 = (Xb**2 + Yb**2 + Pb**2) / 2
    dV1 = total_derivative(V1, rates)
    eq25 = sp.expand(
        Xb * (vx - Vr * c + wz * Ye + z1 * l1 - l2)
        + Yb * (vy + Vr * s - wz * Xe + z3 * l3 - l4)
        + Pb * (wz - wr + z5 * l5 - l6)
    )
    ad = (Vr * c - wz * Ye - z1 * l1 - KX * Xb, -Vr * s + wz * Xe - z3 * l3 - KY * Yb, wr - z5 * l5 - KP * Pb)
    Z = (vx - ad[0] - l2, vy - ad[1] - l4, wz - ad[2] - l6)  # (26)-(28)
    eq32 = sp.expand(Xb * (Z[0] - KX * Xb) + Yb * (Z[1] - KY * Yb) + Pb * (Z[2] - KP * Pb))
    V2 = V1 + (Z[0] ** 2 + Z[1] ** 2 + Z[2] ** 2) / 2  # (33)
    eq35 = sp.expand(
        -KX * Xb**2 - KY * Yb**2 - KP * Pb**2 + Xb * Z[0] + Yb * Z[1] + Pb * Z[2]
        - K1 * Z[0] ** 2 - K2 * Z[1] ** 2 - K3 * Z[2] ** 2
    )  # fmt: skip
    conditions = [total_derivative(Zi, rates) + Ki * Zi for Zi, Ki in zip(Z, (K1, K2, K3), strict=True)]
    sol = sp.solve(conditions, [v1, v2, v3], dict=True)[0]
    v = tuple(sp.expand(sol[a]) for a in (v1, v2, v3))
    M = sp.Matrix([[1, 0, Ye], [0, 1, -Xe], [0, 0, 1]])
    gamma = tuple(sp.expand(a) for a in M * sp.Matrix(v))
    dYe, dXe, dpe = rates[Ye], rates[Xe], rates[pe]
    gamma_printed = (
        -f1 - f3 * Ye + dVr * c - Vr * s * (dpe - dpbr) - wz * dYe,  # (37a)
        -f2 + f3 * Xe - dVr * s + wz * dXe - Vr * c * (dpe - dpbr),  # (37b)
        -f3 + dwr - z5 * (-z5 * l5 + l6) - z6 * l6 - KP * total_derivative(Pb, rates) - K3 * Z[2],  # (37c)
    )
    missing_design = (
        -z1 * (-z1 * l1 + l2) - z2 * l2 - KX * total_derivative(Xb, rates) - K1 * Z[0],
        -z3 * (-z3 * l3 + l4) - z4 * l4 - KY * total_derivative(Yb, rates) - K2 * Z[1],
        sp.Integer(0),
    )
    return Derivation(
        sym=sym, rates=rates, modified=(Xb, Yb, Pb), alpha_d=ad, Z=Z, V1=V1, V2=V2, dV1=dV1,
        eq25=eq25, eq32=eq32, eq35=eq35, v=v, gamma=gamma,
        gamma_printed=tuple(sp.expand(a) for a in gamma_printed),
        missing_design=tuple(sp.expand(a) for a in missing_design),
    )  # fmt: skip


@lru_cache(maxsize=1)
def nominal_inputs_function():
    """The derived ``v`` of :func:`derive`, lambdified with NumPy.

    Returns ``fun(error, velocity, aux, reference, f, gains) -> ndarray (3,)`` with ``f = (f1, f2,
    f3)`` (from :func:`fishlab.model.body_terms`) and ``gains = (K_Xe, K_Ye, K_psie, K1, K2, K3,
    zeta_1..zeta_6)``; the other arguments as in :meth:`fishlab.control.Backstepping.nominal_inputs`.
    """
    d = derive()
    s = d.sym
    order = (
        ["X_e", "Y_e", "psi_e", "v_cx", "v_cy", "omega_z"] + [f"lambda_{i}" for i in range(1, 7)]
        + ["V_r", "dV_r", "psibar_r", "dpsibar_r", "omega_r", "domega_r", "f1", "f2", "f3"]
        + ["K_Xe", "K_Ye", "K_psie", "K1", "K2", "K3"] + [f"zeta_{i}" for i in range(1, 7)]
    )  # fmt: skip
    fun = sp.lambdify([s[n] for n in order], list(d.v), modules="numpy")

    def nominal(error, velocity, aux, reference, f, gains):
        args = [*error, *velocity, *aux, *reference, *f, *gains]
        return np.array(fun(*(float(a) for a in args)), dtype=float)

    return nominal


def compact_missing_terms(d: Derivation) -> tuple[sp.Expr, sp.Expr]:
    """``Gamma_1 - (37a)`` and ``Gamma_2 - (37b)`` written with placeholder symbols for
    ``dXbar_e/dt, Zbar_1`` and ``dYbar_e/dt, Zbar_2`` (for display; exact rewrites, asserted)."""
    s = d.sym
    out = []
    rows = (("X_e", "lambda_1", "K_Xe", "K1"), ("Y_e", "lambda_3", "K_Ye", "K2"))
    for i, (err, lam, K, Kz) in enumerate(rows):
        name = err[0]
        rate, zbar = sp.symbols(rf"\dot{{\bar{{{name}}}}}_e \bar{{Z}}_{i + 1}")
        missing = sp.expand(d.gamma[i] - d.gamma_printed[i])
        rate_expr = sp.expand(d.rates[s[err]] - d.rates[s[lam]])
        compact = sp.expand(missing + s[K] * (rate_expr - rate) + s[Kz] * (d.Z[i] - zbar))
        back = compact.subs({rate: rate_expr, zbar: d.Z[i]})
        if sp.expand(back - missing) != 0:
            raise AssertionError("compact_missing_terms: rewrite is not exact")
        out.append(compact)
    return out[0], out[1]


@dataclass(frozen=True)
class DerivationStages:
    """The stages of section III for display, in compact symbols, each checked against the full form.

    ``error_model``: ``Eq(e, R (F - T))``, (14) with the rotation ``rotation`` (15);
    ``aux``: the six equations of the auxiliary system (23); ``V1`` (24), ``V2`` (33): Lyapunov
    functions in the modified errors ``Xbar_e, Ybar_e, psibar_e`` and ``Zbar_1..3``;
    ``dV2``: ``dV2/dt`` with the derived nominal inputs, i.e. (35); ``gamma``: ``Gamma_1..3`` (36)
    written with the rates ``dX_e/dt, ...``, ``dXbar_e/dt, ...`` and ``Zbar_i`` as symbols.
    ``substitutions`` maps every compact symbol to its full expression: substituting gives the
    fields of :class:`Derivation` exactly (checked by :func:`derivation_stages`).
    """

    error_model: sp.Eq
    rotation: sp.Matrix
    aux: tuple
    V1: sp.Expr
    V2: sp.Expr
    dV2: sp.Expr
    gamma: tuple
    substitutions: dict


@lru_cache(maxsize=1)
def derivation_stages() -> DerivationStages:
    """:class:`DerivationStages` of :func:`derive`; raises ``AssertionError`` if a compact form
    does not expand to the derived one."""
    d = derive()
    g = d.sym.__getitem__
    X, Y, psi, Xr, Yr, psir = sp.symbols("X Y psi X_r Y_r psi_r", real=True)
    R = sp.Matrix([[sp.cos(psi), sp.sin(psi), 0], [-sp.sin(psi), sp.cos(psi), 0], [0, 0, 1]])  # (15)
    e = sp.Matrix([g("X_e"), g("Y_e"), g("psi_e")])
    error_model = sp.Eq(e, sp.MatMul(R, sp.Matrix([X - Xr, Y - Yr, psi - psir]), evaluate=False))
    t = sp.Symbol("t", real=True)
    aux = tuple(sp.Eq(sp.Derivative(sp.Function(f"lambda_{i}")(t), t), d.rates[g(f"lambda_{i}")])
                for i in range(1, 7))  # fmt: skip
    bars = sp.symbols(r"\bar{X}_e \bar{Y}_e \bar{\psi}_e", real=True)
    zs = sp.symbols(r"\bar{Z}_1 \bar{Z}_2 \bar{Z}_3", real=True)
    dbars = sp.symbols(r"\dot{\bar{X}}_e \dot{\bar{Y}}_e \dot{\bar{\psi}}_e", real=True)
    derrs = sp.symbols(r"\dot{X}_e \dot{Y}_e \dot{\psi}_e", real=True)
    subs = {**dict(zip(bars, d.modified, strict=True)), **dict(zip(zs, d.Z, strict=True)),
            **{db: total_derivative(m, d.rates) for db, m in zip(dbars, d.modified, strict=True)},
            **{de: d.rates[g(n)] for de, n in zip(derrs, ("X_e", "Y_e", "psi_e"), strict=True)}}  # fmt: skip
    V1 = (bars[0] ** 2 + bars[1] ** 2 + bars[2] ** 2) / 2
    V2 = V1 + (zs[0] ** 2 + zs[1] ** 2 + zs[2] ** 2) / 2
    KX, KY, KP, K1, K2, K3 = (g(n) for n in ("K_Xe", "K_Ye", "K_psie", "K1", "K2", "K3"))
    dV2 = (-KX * bars[0] ** 2 - KY * bars[1] ** 2 - KP * bars[2] ** 2 + bars[0] * zs[0] + bars[1] * zs[1]
           + bars[2] * zs[2] - K1 * zs[0] ** 2 - K2 * zs[1] ** 2 - K3 * zs[2] ** 2)  # fmt: skip
    z = [g(f"zeta_{i}") for i in range(1, 7)]
    lam = [g(f"lambda_{i}") for i in range(1, 7)]
    names = "f1 f2 f3 omega_z V_r dV_r dpsibar_r domega_r".split()
    f1, f2, f3, wz, Vr, dVr, dpbr, dwr = (g(n) for n in names)
    c, s_ = sp.cos(g("psi_e") - g("psibar_r")), sp.sin(g("psi_e") - g("psibar_r"))
    gamma = (
        -f1 - f3 * g("Y_e") + dVr * c - Vr * s_ * (derrs[2] - dpbr) - wz * derrs[1]
        - z[0] * (-z[0] * lam[0] + lam[1]) - z[1] * lam[1] - KX * dbars[0] - K1 * zs[0],
        -f2 + f3 * g("X_e") - dVr * s_ + wz * derrs[0] - Vr * c * (derrs[2] - dpbr)
        - z[2] * (-z[2] * lam[2] + lam[3]) - z[3] * lam[3] - KY * dbars[1] - K2 * zs[1],
        -f3 + dwr - z[4] * (-z[4] * lam[4] + lam[5]) - z[5] * lam[5] - KP * dbars[2] - K3 * zs[2],
    )  # fmt: skip
    for compact, full in ((V1, d.V1), (V2, d.V2), (dV2, d.eq35), (dV2, d.dV2(d.v)),
                          *zip(gamma, d.gamma, strict=True)):  # fmt: skip
        if sp.expand(compact.subs(subs) - full) != 0:
            raise AssertionError(f"derivation_stages: {compact} does not expand to the derived form")
    return DerivationStages(error_model=error_model, rotation=R, aux=aux, V1=V1, V2=V2, dV2=dV2,
                            gamma=gamma, substitutions=subs)  # fmt: skip


def nominal_inputs_discrepancy(nominal_inputs, robot, gains, rng: np.random.Generator, samples: int = 250,
                               wide_from: int = 200) -> float:  # fmt: skip
    """Largest relative difference between an implementation of the nominal inputs (36) and the
    derivation (:func:`nominal_inputs_function`) at random points.

    ``nominal_inputs(error, velocity, aux, reference)`` is e.g.
    :meth:`fishlab.control.Backstepping.nominal_inputs` of a controller with ``gains`` (a
    :class:`fishlab.control.BacksteppingGains`) on ``robot``. Points: errors (m, m, rad) of
    0.5 m, 0.5 m, 1.5 rad standard deviation, body velocities of 0.05 m/s, 0.03 m/s, 0.3 rad/s,
    auxiliary states of 0.3, reference speeds of cm/s; from sample ``wide_from`` on the position
    errors and auxiliary states are 50 times larger (far from the reference). The difference of
    each component is taken relative to ``1 + |derived|``.
    """
    from fishlab.model import body_terms

    fun = nominal_inputs_function()
    gain_tuple = (gains.K_Xe, gains.K_Ye, gains.K_psie, gains.K1, gains.K2, gains.K3, *gains.zetas)
    worst = 0.0
    for k in range(samples):
        scale = 1.0 if k < wide_from else 50.0
        e = rng.normal(size=3) * [0.5 * scale, 0.5 * scale, 1.5]
        vel, aux = rng.normal(size=3) * [0.05, 0.03, 0.3], rng.normal(size=6) * 0.3 * scale
        ref = [abs(rng.normal()) * 0.01, rng.normal() * 1e-3, rng.uniform(-np.pi, np.pi), rng.normal() * 0.01,
               rng.normal() * 0.02, rng.normal() * 1e-3]  # fmt: skip
        expected = fun(e, vel, aux, ref, [float(a) for a in body_terms(*vel, robot)], gain_tuple)
        got = np.asarray(nominal_inputs(e, vel, aux, ref), dtype=float)
        worst = max(worst, float(np.max(np.abs(got - expected) / (1.0 + np.abs(expected)))))
    return worst
