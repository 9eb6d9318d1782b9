"""Robot parameters (Table I) and fin-beat patterns (eq. 9), validated on construction.

All quantities are SI with angles in radians. The single source of every value is
``data/robot.toml``; :meth:`RobotParams.paper` loads it. Degrees appear only in that file
(keys ending in ``_deg``).

Names of the fin-beat quantities (eq. 9), the same everywhere in fishlab except one fixed public
signature: ``gamma0`` is the bias ``gamma_0``; ``gamma_A`` the amplitude (``gamma_AR``,
``gamma_AL`` for the right and left fin: fields of commands, session-log columns, records);
``zeta`` the power-to-recovery ratio the paper writes ``zeta_f``. :class:`FinBeat` keeps its
documented public signature ``FinBeat(gamma0, gammaA, period, zeta)``: its ``gammaA`` is
``gamma_A``. The robot's bounds are ``amplitude_max`` (``gamma_A,max``), ``zeta_min``,
``zeta_max``; functions take the amplitude as an argument named ``amplitude``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path

from fishlab.config import (
    DATA_DIR,
    Bound,
    ParameterError,
    _is_number,
    check_bounds,
    data_path,
    load_toml_table,
    read_toml_strict,
    schema_keys,
)

__all__ = [
    "DATA_DIR",
    "FinBeat",
    "ParameterError",
    "RobotParams",
    "data_path",
    "load_toml_table",
    "read_toml_strict",
    "robot_toml_text",
]

# TOML (section, key) -> dataclass field; angles in degrees are converted after reading.
_ROBOT_SCHEMA: dict[str, dict[str, str]] = {
    "body": {
        "length": "body_length",
        "height": "body_height",
        "fin_offset": "fin_offset",
        "mass": "body_mass",
        "inertia": "body_inertia",
        "added_mass_x": "added_mass_x",
        "added_mass_y": "added_mass_y",
        "added_inertia": "added_inertia",
        "wetted_area": "wetted_area",
        "drag_coef": "drag_coef",
        "lift_coef": "lift_coef",
        "moment_coef": "moment_coef",
    },
    "fin": {
        "span": "fin_span",
        "chord": "fin_chord",
        "mass": "fin_mass",
        "effective_mass": "fin_effective_mass",
        "normal_force_coef": "normal_force_coef",
    },
    "water": {"density": "water_density"},
    "servo": {"angle_min_deg": "servo_min", "angle_max_deg": "servo_max"},
    "fin_beat": {
        "bias_deg": "gamma0",
        "period": "period",
        "amplitude_max_deg": "amplitude_max",
        "zeta_min": "zeta_min",
        "zeta_max": "zeta_max",
    },
}
_DEGREE_FIELDS = ("servo_min", "servo_max", "gamma0", "amplitude_max")
# field -> (section, key) for error messages
_FIELD_SOURCE = {name: (sec, key) for sec, keys in _ROBOT_SCHEMA.items() for key, name in keys.items()}
# Plausibility bounds of a robot file, in its units (checked by from_toml after the relations of
# __post_init__): a small fin-driven robot in water. The fin-beat limits are the radio link's
# protocol ranges (fishlab.hardware.link: period 0.05-60 s, amplitude <= 90 deg, zeta <= 6.5).
_ROBOT_BOUNDS = {
    "body_length": Bound(0, 2, "m", lo_open=True), "body_height": Bound(0, 2, "m", lo_open=True),
    "fin_offset": Bound(0, 1, "m", lo_open=True), "body_mass": Bound(0, 50, "kg", lo_open=True),
    "body_inertia": Bound(0, 10, "kg m^2", lo_open=True), "added_mass_x": Bound(-50, 50, "kg"),
    "added_mass_y": Bound(-50, 50, "kg"), "added_inertia": Bound(-10, 10, "kg m^2"),
    "wetted_area": Bound(0, 10, "m^2", lo_open=True), "drag_coef": Bound(0, 10), "lift_coef": Bound(0, 10),
    "moment_coef": Bound(0, 10, "kg m^2"), "fin_span": Bound(0, 1, "m", lo_open=True),
    "fin_chord": Bound(0, 1, "m", lo_open=True), "fin_mass": Bound(0, 10, "kg", lo_open=True),
    "fin_effective_mass": Bound(0, 10, "kg", lo_open=True), "normal_force_coef": Bound(0, 100, lo_open=True),
    "water_density": Bound(500, 2000, "kg/m^3"), "servo_min": Bound(0, 180, "deg"),
    "servo_max": Bound(0, 180, "deg"), "gamma0": Bound(0, 180, "deg", lo_open=True, hi_open=True),
    "period": Bound(0.05, 60, "s"), "amplitude_max": Bound(0, 90, "deg", lo_open=True),
    "zeta_min": Bound(0.05, 1), "zeta_max": Bound(1, 6.5),
}  # fmt: skip


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of the robot (Table I) and its fin-beat limits (section IV-B).

    Attributes (SI units, radians)
    ------------------------------
    body_length, body_height : m, drawing only.
    fin_offset : m, ``C_p``, centre of mass to each fin pivot.
    body_mass : kg, ``m_b``.  body_inertia : kg m^2, ``J_bz``.
    added_mass_x, added_mass_y : kg, ``m_ax``, ``m_ay`` (negative in Table I's convention).
    added_inertia : kg m^2, ``J_az``.
    wetted_area : m^2, ``S_A``.  drag_coef, lift_coef : -, ``C_D``, ``C_L``.
    moment_coef : kg m^2, ``C_M``.
    fin_span, fin_chord : m, ``S_p``, ``D_p``.  fin_mass, fin_effective_mass : kg, ``m_pf``, ``m_p``.
    normal_force_coef : -, ``lambda``.  water_density : kg/m^3, ``rho``.
    servo_min, servo_max : rad, the fin angle range the servo reaches.
    gamma0 : rad, fin-beat bias (fixed).  period : s, ``T_p`` (fixed).
    amplitude_max : rad, ``gamma_A,max``.  zeta_min, zeta_max : -, ``zeta_f`` bounds.
    source : str, where the values came from (used in error messages).
    """

    body_length: float
    body_height: float
    fin_offset: float
    body_mass: float
    body_inertia: float
    added_mass_x: float
    added_mass_y: float
    added_inertia: float
    wetted_area: float
    drag_coef: float
    lift_coef: float
    moment_coef: float
    fin_span: float
    fin_chord: float
    fin_mass: float
    fin_effective_mass: float
    normal_force_coef: float
    water_density: float
    servo_min: float
    servo_max: float
    gamma0: float
    period: float
    amplitude_max: float
    zeta_min: float
    zeta_max: float
    source: str = "<RobotParams>"

    def __post_init__(self):
        def fail(name, value, bound):
            sec, key = _FIELD_SOURCE[name]
            shown = math.degrees(value) if name in _DEGREE_FIELDS else value
            raise ParameterError(f"{self.source}: [{sec}] {key} = {shown!r} {bound}")

        for f in fields(self):
            if f.name == "source":
                continue
            value = getattr(self, f.name)
            if not _is_number(value) or not math.isfinite(value):
                fail(f.name, value, "must be a finite number")
        positive = (
            "body_length", "body_height", "fin_offset", "body_mass", "body_inertia",
            "wetted_area", "fin_span", "fin_chord", "fin_mass", "fin_effective_mass",
            "normal_force_coef", "water_density", "period", "zeta_min", "zeta_max",
        )  # fmt: skip
        for name in positive:
            if getattr(self, name) <= 0:
                fail(name, getattr(self, name), "must be > 0")
        for name in ("drag_coef", "lift_coef", "moment_coef"):
            if getattr(self, name) < 0:
                fail(name, getattr(self, name), "must be >= 0")
        if self.m1 <= 0:
            fail("added_mass_x", self.added_mass_x, f"must be < body mass {self.body_mass} (m1 > 0)")
        if self.m2 <= 0:
            fail("added_mass_y", self.added_mass_y, f"must be < body mass {self.body_mass} (m2 > 0)")
        if self.J3 <= 0:
            fail("added_inertia", self.added_inertia, f"must be < body inertia {self.body_inertia}")
        if not 0.0 <= self.servo_min < self.servo_max <= math.pi:
            fail("servo_max", self.servo_max, "must satisfy 0 <= angle_min_deg < angle_max_deg <= 180")
        if not self.servo_min < self.gamma0 < self.servo_max:
            fail("gamma0", self.gamma0, "must lie inside the servo range")
        if not 0.0 < self.amplitude_max:
            fail("amplitude_max", self.amplitude_max, "must be > 0")
        if self.gamma0 - self.amplitude_max < self.servo_min - 1e-12:
            fail("amplitude_max", self.amplitude_max,
                 f"exceeds the servo range: bias - amplitude < angle_min_deg "
                 f"({math.degrees(self.servo_min)} deg)")  # fmt: skip
        if self.gamma0 + self.amplitude_max > self.servo_max + 1e-12:
            fail("amplitude_max", self.amplitude_max,
                 f"exceeds the servo range: bias + amplitude > angle_max_deg "
                 f"({math.degrees(self.servo_max)} deg)")  # fmt: skip
        if not self.zeta_min <= 1.0 <= self.zeta_max:
            fail("zeta_min", self.zeta_min, "must satisfy 0 < zeta_min <= 1 <= zeta_max")

    # --- construction -------------------------------------------------------------------
    @classmethod
    def from_toml(cls, path) -> RobotParams:
        """Load and validate a robot file laid out like ``data/robot.toml``."""
        values = load_toml_table(Path(path), _ROBOT_SCHEMA)
        raw = dict(values)
        for name in _DEGREE_FIELDS:
            values[name] = math.radians(values[name])
        robot = cls(**values, source=str(path))
        check_bounds(path, raw, _ROBOT_BOUNDS, schema_keys(_ROBOT_SCHEMA))
        return robot

    @classmethod
    def paper(cls) -> RobotParams:
        """Table I of the paper, with the section IV-B fin-beat limits (``data/robot.toml``)."""
        return cls.from_toml(data_path("robot.toml"))

    def save(self, path, header: Sequence[str] = (), overwrite: bool = False) -> Path:
        """Write this robot to a NEW file laid out like ``data/robot.toml`` (:func:`robot_toml_text`).

        ``header``: comment lines put first (provenance: what the values are and where they came
        from). Never writes into the shipped data folder (``ParameterError``); an existing file is
        replaced only with ``overwrite`` (else ``FileExistsError``). The file is read back and
        must give this robot again. Returns the path.
        """
        path = Path(path)
        if path.resolve().is_relative_to(DATA_DIR.resolve()):
            raise ParameterError(f"{path}: fishlab never writes into its shipped data folder {DATA_DIR}; "
                                 "choose a path of your own")  # fmt: skip
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path} exists (pass overwrite=True to replace it)")
        text = robot_toml_text(self, header)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        back = RobotParams.from_toml(path)
        for f in fields(self):
            if f.name != "source" and not math.isclose(getattr(back, f.name), getattr(self, f.name),
                                                        rel_tol=1e-15, abs_tol=1e-300):  # fmt: skip
                raise AssertionError(f"RobotParams.save: {f.name} changed in the round trip through {path}")
        return path

    def with_values(self, **changes) -> RobotParams:
        """A copy with some fields changed (validated again), e.g. ``drag_coef=1.2 * C_D``."""
        return replace(self, **changes)

    def with_overrides(self, overrides: Mapping[str, float]) -> RobotParams:
        """A copy with entries of the robot file replaced, validated like the file itself.

        Parameters
        ----------
        overrides : mapping
            ``{"section.key": value}`` in the units of ``data/robot.toml`` (SI; keys ending in
            ``_deg`` in degrees), e.g. ``{"body.added_inertia": -2.0e-3}`` (kg m^2) or
            ``{"fin_beat.amplitude_max_deg": 30.0}``. Empty: ``self`` unchanged.

        Raises
        ------
        ParameterError
            Naming the key: not of the form ``section.key``, an unknown section or key, a value
            that is not a number, or a value out of its bound (the checks of the file: its
            relations, e.g. ``J_az`` must stay below ``J_bz``, and its plausible ranges).
        """
        if not isinstance(overrides, Mapping):
            raise ParameterError(f"robot overrides must be a mapping of 'section.key' to numbers, "
                                 f"got {type(overrides).__name__}")  # fmt: skip
        changes: dict[str, float] = {}
        in_file_units: dict[str, float] = {}
        for name, value in overrides.items():
            section, _, key = name.partition(".") if isinstance(name, str) else ("", "", "")
            if not section or not key or "." in key:
                raise ParameterError(f"robot override {name!r}: expected 'section.key', "
                                     f"e.g. 'body.added_inertia'")  # fmt: skip
            if section not in _ROBOT_SCHEMA:
                raise ParameterError(f"robot override {name!r}: unknown section [{section}] "
                                     f"(expected one of {sorted(_ROBOT_SCHEMA)})")  # fmt: skip
            if key not in _ROBOT_SCHEMA[section]:
                raise ParameterError(f"robot override {name!r}: [{section}] has no key '{key}' "
                                     f"(expected one of {sorted(_ROBOT_SCHEMA[section])})")  # fmt: skip
            if not _is_number(value):
                raise ParameterError(f"robot override {name} = {value!r} has type "
                                     f"{type(value).__name__}, expected a number")  # fmt: skip
            field_name = _ROBOT_SCHEMA[section][key]
            in_file_units[field_name] = float(value)
            changes[field_name] = math.radians(value) if field_name in _DEGREE_FIELDS else float(value)
        if not changes:
            return self
        source = f"{self.source} with overrides {{{', '.join(overrides)}}}"
        robot = replace(self, **changes, source=source)  # the relations of __post_init__
        bounds = {name: _ROBOT_BOUNDS[name] for name in in_file_units}  # the file's plausible ranges
        check_bounds(source, in_file_units, bounds, schema_keys(_ROBOT_SCHEMA))
        return robot

    def with_slender_body_yaw_inertia(self) -> RobotParams:
        """A labelled variant beyond the paper: ``J_az`` from slender-body theory (kg m^2).

        Table I's ``J_az = -2.7e-5 kg m^2`` (only 6 % of ``J_bz``) is implausibly small for a
        body that yaws through water. Slender-body (strip) theory gives each cross-section of
        local height ``h(x)`` the lateral added mass per unit length ``rho pi h(x)^2 / 4`` (a flat
        plate of width ``h`` moving broadside); a section at ``x`` from the centre moves
        sideways at ``omega x`` when the body yaws, so the yaw added inertia is

            -J_az = int_{-L/2}^{L/2} rho pi h(x)^2 / 4 x^2 dx.

        With the elliptic profile ``h(x) = H sqrt(1 - (2x/L)^2)`` of a body of length ``L`` and
        height ``H`` the integral is ``rho pi H^2 L^3 / 120``, so (eq. 7's sign convention,
        ``J3 = J_bz - J_az``)

            J_az = -rho pi H^2 L^3 / 120,

        about ``-2.0e-3 kg m^2`` for Table I's ``L = 0.198 m``, ``H = 0.1 m`` (``J3`` about
        ``2.46e-3 kg m^2``, 5.4 times Table I's). No new number is stored: the value is derived
        from ``body_length``, ``body_height`` and ``water_density``. Every other field is
        unchanged. This is NOT the paper's robot; results obtained with it are labelled
        "slender-body yaw variant".
        """
        return self.with_values(
            added_inertia=-self.water_density * math.pi * self.body_height**2 * self.body_length**3 / 120
        )

    # --- derived quantities (eq. 7-8) ---------------------------------------------------
    @property
    def m1(self) -> float:
        """``m1 = m_b - m_ax`` in kg (eq. 7)."""
        return self.body_mass - self.added_mass_x

    @property
    def m2(self) -> float:
        """``m2 = m_b - m_ay`` in kg (eq. 7)."""
        return self.body_mass - self.added_mass_y

    @property
    def J3(self) -> float:
        """``J3 = J_bz - J_az`` in kg m^2 (eq. 7)."""
        return self.body_inertia - self.added_inertia

    @property
    def c1(self) -> float:
        """``c1 = rho S_A C_D / 2`` in kg/m (eq. 8)."""
        return 0.5 * self.water_density * self.wetted_area * self.drag_coef

    @property
    def c2(self) -> float:
        """``c2 = rho S_A C_L / 2`` in kg/m (eq. 8)."""
        return 0.5 * self.water_density * self.wetted_area * self.lift_coef

    @property
    def c4(self) -> float:
        """``c4 = C_M / J3`` (dimensionless per rad^2; f3 gets ``-c4 omega^2 sgn(omega)``, eq. 8)."""
        return self.moment_coef / self.J3

    @property
    def fin_force_coef(self) -> float:
        """``rho lambda D_p / 2`` in kg/m^2: a span element's normal force per unit length is this
        times ``w|w|`` (docs/design.md, decision 4)."""
        return 0.5 * self.water_density * self.normal_force_coef * self.fin_chord

    def beat(self, amplitude: float, zeta: float) -> FinBeat:
        """A fin beat with this robot's fixed bias and period."""
        return FinBeat(self.gamma0, amplitude, self.period, zeta)

    def check_beat(self, beat: FinBeat, name: str = "beat") -> None:
        """Raise ``ParameterError`` unless ``beat`` stays within the servo range and the
        section IV-B bounds (``0 <= gamma_A <= gamma_A,max``, ``zeta_min <= zeta <= zeta_max``)."""
        if beat.gammaA > self.amplitude_max + 1e-12:
            raise ParameterError(
                f"{name}: gammaA = {math.degrees(beat.gammaA):.6g} deg exceeds "
                f"amplitude_max_deg = {math.degrees(self.amplitude_max):.6g} deg ({self.source})"
            )
        lo, hi = beat.gamma0 - beat.gammaA, beat.gamma0 + beat.gammaA
        if lo < self.servo_min - 1e-12 or hi > self.servo_max + 1e-12:
            raise ParameterError(
                f"{name}: fin sweeps [{math.degrees(lo):.6g}, {math.degrees(hi):.6g}] deg, outside "
                f"the servo range [{math.degrees(self.servo_min):.6g}, "
                f"{math.degrees(self.servo_max):.6g}] deg ({self.source})"
            )
        if not self.zeta_min - 1e-12 <= beat.zeta <= self.zeta_max + 1e-12:
            raise ParameterError(
                f"{name}: zeta = {beat.zeta:.6g} outside [zeta_min, zeta_max] = "
                f"[{self.zeta_min:.6g}, {self.zeta_max:.6g}] ({self.source})"
            )


@dataclass(frozen=True)
class FinBeat:
    """One fin's beat pattern, eq. (9).

    Attributes
    ----------
    gamma0 : float
        Bias ``gamma_0`` in rad, in (0, pi).
    gammaA : float
        Amplitude ``gamma_A`` in rad, ``0 <= gammaA``; the fin sweeps
        ``[gamma0 - gammaA, gamma0 + gammaA]``, which must stay in [0, pi].
    period : float
        Fin-beat period ``T_p`` in s, > 0.
    zeta : float
        Power-to-recovery ratio of angular velocities, in (0, inf): the power stroke lasts
        ``T_p / (zeta + 1)``, the recovery ``zeta T_p / (zeta + 1)``; zeta > 1 pushes forward.
    """

    gamma0: float
    gammaA: float
    period: float
    zeta: float

    def __post_init__(self):
        for name in ("gamma0", "gammaA", "period", "zeta"):
            value = getattr(self, name)
            if not _is_number(value) or not math.isfinite(value):
                raise ParameterError(f"FinBeat.{name} = {value!r} must be a finite number")
        if self.period <= 0:
            raise ParameterError(f"FinBeat.period = {self.period!r} s must be > 0")
        if self.zeta <= 0:
            raise ParameterError(f"FinBeat.zeta = {self.zeta!r} must be in (0, inf)")
        if self.gammaA < 0:
            raise ParameterError(f"FinBeat.gammaA = {self.gammaA!r} rad must be >= 0")
        if self.gamma0 - self.gammaA < -1e-12 or self.gamma0 + self.gammaA > math.pi + 1e-12:
            raise ParameterError(
                f"FinBeat: gamma0 +- gammaA = [{self.gamma0 - self.gammaA!r}, "
                f"{self.gamma0 + self.gammaA!r}] rad must stay within [0, pi]"
            )

    @property
    def power_time(self) -> float:
        """Duration of the power stroke ``T_p / (zeta + 1)`` in s (eq. 9)."""
        return self.period / (self.zeta + 1.0)

    @property
    def still(self) -> bool:
        """True when the fin does not move (zero amplitude)."""
        return self.gammaA == 0.0


_LINE = re.compile(r"^(?P<key>\w+)(?P<eq>\s*=\s*)(?P<value>[^\s#]+)(?P<gap>\s*)(?P<comment>#.*)?$")


def robot_toml_text(robot: RobotParams, header: Sequence[str] = (), template=None) -> str:
    """The text of a robot file for ``robot``, laid out like ``template`` (``data/robot.toml``).

    Every ``key = value`` of the template keeps its comment (unit and meaning); the value is the
    robot's (degrees for keys ending in ``_deg``), written with Python's shortest round-trip repr
    unless the template's own text already gives the same number (then unchanged). The
    template's leading comment block (what Table I is) is replaced by ``header`` (comment lines)
    and a line naming the layout.
    """
    template = data_path("robot.toml") if template is None else Path(template)
    lines = template.read_text().splitlines()
    start = next((i for i, line in enumerate(lines) if not line.startswith("#")), len(lines))
    out = [f"# {h}".rstrip() for h in header]
    out.append("# Layout, keys and units as fishlab's data/robot.toml (SI; degrees in keys ending in _deg).")
    section = None
    for line in lines[start:]:
        stripped = line.strip()
        if stripped.startswith("[") and stripped.endswith("]"):
            section = stripped[1:-1].strip()
        m = _LINE.match(line)
        name = _ROBOT_SCHEMA.get(section, {}).get(m["key"]) if m else None
        if name is None:
            out.append(line)
            continue
        value = getattr(robot, name)
        shown = math.degrees(value) if name in _DEGREE_FIELDS else value
        old = float(m["value"])
        same = math.radians(old) == value if name in _DEGREE_FIELDS else old == value
        text = m["value"] if same else repr(float(shown))
        new = f"{m['key']}{m['eq']}{text}"
        if m["comment"]:
            column = len(m["key"]) + len(m["eq"]) + len(m["value"]) + len(m["gap"])
            new = new.ljust(column) if len(new) + 2 <= column else new + "  "
            new += m["comment"]
        out.append(new)
    return "\n".join(out) + "\n"
