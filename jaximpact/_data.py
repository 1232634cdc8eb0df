"""Experimental rebound data: the file layout, validation with line numbers, built-in data sets.

A data file is a CSV in the long ("tidy") layout, one measured value a row:

```
# Any number of comment lines, anywhere; blank lines are allowed too.
# Source: who measured it, where it was published.
# setup: radius_m=0.0025, density_kg_m3=4000, particle=false
angle_deg,speed_m_s,quantity,value
30.0,3.9,tangential_cor,0.69
```

- `angle_deg`: angle between the approach velocity of the body's centre and the surface normal, in
  `[0, 90)` (0 = head-on).
- `speed_m_s`: approach speed of the body's centre, `> 0`.
- `quantity`: one of [`QUANTITIES`][]; `value`: the measured value, finite.

An optional machine-readable `# setup:` comment line describes the body (see [`SphereSetup`][]); its
keys are `radius_m`, `density_kg_m3`, `mass_kg`, `inertia_factor` (numbers, `2/5` style fractions
allowed), `particle` (`true`/`false`) and `description`, which must come last and takes the rest of
the line. Several `# setup:` lines are merged. The key `setup` must be written in lower case: a
prose `# Set-up:` line is just a comment.

Every problem raises [`DataError`][], naming the file, the 1-based line number and the problem;
nothing is dropped silently. This module is pure numpy.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from fractions import Fraction
from importlib import resources
from pathlib import Path

import numpy as np

from ._sphere import OBSERVABLES, SOLID_SPHERE

__all__ = [
    "DATASETS",
    "QUANTITIES",
    "DataError",
    "DataWarning",
    "Dataset",
    "SphereSetup",
    "load_csv",
    "load_dataset",
    "resolve_dataset",
]

QUANTITIES = OBSERVABLES
"""The quantities a data file may hold: [`OBSERVABLES`][] (the same tuple; its docstring defines
each)."""

COLUMNS: tuple[str, ...] = ("angle_deg", "speed_m_s", "quantity", "value")

_STEEL_DENSITY = 7800.0


class DataError(ValueError):
    """A problem in a data file.

    The message reads `FILE, line N: PROBLEM` (or `FILE: PROBLEM` when no line applies), with `N`
    counted from 1 as an editor shows it, comment and blank lines included.

    **Arguments:**

    - `file`: the file's name or path, as given.
    - `line`: the 1-based line number, or `None`.
    - `problem`: what is wrong, in words.

    The three are kept as attributes of the same names.
    """

    def __init__(self, file: str, line: int | None, problem: str):
        self.file = file
        self.line = line
        self.problem = problem
        where = f"{file}, line {line}" if line is not None else f"{file}"
        super().__init__(f"{where}: {problem}")

    def __reduce__(self):
        return (type(self), (self.file, self.line, self.problem))


class DataWarning(UserWarning):
    """Data that are valid but implausible for their quantity: a coefficient of restitution above
    1.5, a loss coefficient above 1, a rebound angle outside [-90, 90] degrees, a negative spin, or
    values that look like percentages (a ratio of 80 rather than 0.8)."""


#: Per quantity: the plausible range (outside it: a `DataWarning`) and the largest magnitude that
#: is not absurd (beyond it: an error). Ratios are at most 100 even in percent.
PLAUSIBLE: dict[str, tuple[float, float, float]] = {
    "normal_cor": (0.0, 1.5, 1e3),
    "tangential_cor": (-1.5, 1.5, 1e3),
    "loss_coefficient": (-0.5, 1.0, 1e3),
    "rebound_spin_rad_s": (0.0, math.inf, 1e7),
    "rebound_angle_deg": (-90.0, 90.0, 360.0),
}
#: The largest approach speed accepted, m/s (far above any impact experiment: check the units).
MAX_SPEED_M_S = 1e5
_RATIOS = ("normal_cor", "tangential_cor", "loss_coefficient")


def _absurd(quantity: str, value: float, speed: float) -> str | None:
    """Why a row's numbers are absurd (an error), or None."""
    limit = PLAUSIBLE[quantity][2]
    if abs(value) > limit:
        return (
            f"value {value!r} is absurd for {quantity} (|value| > {limit:g}): check the column "
            "and its units"
        )
    if speed > MAX_SPEED_M_S:
        return (
            f"speed_m_s {speed!r} is absurd (> {MAX_SPEED_M_S:g} m/s): check the column and its "
            "units (m/s)"
        )
    return None


def _implausible(quantity: np.ndarray, value: np.ndarray) -> list[tuple[str, np.ndarray, str]]:
    """`(quantity, indices, problem)` for every quantity with implausible values."""
    out = []
    for q, (lo, hi, _) in PLAUSIBLE.items():
        idx = np.nonzero(quantity == q)[0]
        if not idx.size:
            continue
        v = value[idx]
        bad = idx[(v < lo) | (v > hi)]
        if not bad.size:
            continue
        vb = value[bad]
        shown = f"{vb.min():g}" if vb.size == 1 else f"{vb.min():g} to {vb.max():g}"
        problem = f"{q} {shown} is outside the plausible range [{lo:g}, {hi:g}]"
        if q in _RATIOS and np.all((np.abs(v) > hi) & (np.abs(v) <= 100)):
            problem += ": the values look like percentages (a ratio is expected: divide by 100)"
        elif q == "rebound_angle_deg" and np.any(np.abs(vb) > 90):
            problem += " (the angle of the rebound velocity from the normal, degrees)"
        out.append((q, bad, problem))
    return out


def check_values(dataset: Dataset, *, warn: bool = True) -> None:
    """Refuse absurd magnitudes (`ValueError` naming the point) and, with `warn`, warn
    ([`DataWarning`][]) about values implausible for their quantity. [`load_csv`][] does the same
    naming file and line; [`jaximpact.fit`][] calls this for data sets built in Python."""
    for i, (q, v, sp) in enumerate(zip(dataset.quantity, dataset.value, dataset.speed_m_s)):
        problem = _absurd(str(q), float(v), float(sp))
        if problem is not None:
            raise ValueError(
                f"{dataset.name}, point {i} ({q} at {dataset.angle_deg[i]:g} deg): {problem}"
            )
    if warn:
        for _, idx, problem in _implausible(dataset.quantity, dataset.value):
            more = f" (and {idx.size - 1} more)" if idx.size > 1 else ""
            warnings.warn(
                f"{dataset.name}, point {idx[0]}{more}: {problem}", DataWarning, stacklevel=4
            )


def _sphere_mass(radius_m: float, density_kg_m3: float) -> float:
    return 4.0 / 3.0 * math.pi * radius_m**3 * density_kg_m3


@dataclass(frozen=True)
class SphereSetup:
    """The body of an experiment: a sphere rebounding from a fixed plane, without initial spin.

    **Arguments:**

    - `radius_m`: radius in metres, `> 0`.
    - `density_kg_m3`: mean density in kg/m^3, `> 0`; may be `None` when `mass_kg` is given, and is
      then derived from it.
    - `mass_kg`: mass in kg; `None` (the default) derives it from radius and density. Given together
      with the density, the two must agree (relative tolerance 1e-6).
    - `inertia_factor`: `J / (m r^2)` about a diameter; `2/5` (the default) is a solid sphere, `2/3`
      a thin shell.
    - `particle`: treat the body as a particle (no rotation, contact-space inverse mass
      `C = I / m`), as Ivanov (1991) does with the sphere data; the inertia factor is then unused.
    - `description`: a line of text: the body, materials, and what was assumed rather than measured.

    Raises `ValueError` on a non-finite or non-positive size, density, mass or inertia factor.
    """

    radius_m: float
    density_kg_m3: float | None
    mass_kg: float | None = None
    inertia_factor: float = SOLID_SPHERE
    particle: bool = False
    description: str = ""

    def __post_init__(self):
        def positive(name, value):
            value = float(value)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"SphereSetup: {name} must be finite and > 0, got {value!r}")
            return value

        radius = positive("radius_m", self.radius_m)
        inertia = positive("inertia_factor", self.inertia_factor)
        if self.density_kg_m3 is None and self.mass_kg is None:
            raise ValueError("SphereSetup: give density_kg_m3 or mass_kg (or both)")
        volume = 4.0 / 3.0 * math.pi * radius**3
        if self.density_kg_m3 is None:
            mass = positive("mass_kg", self.mass_kg)
            density = mass / volume
        else:
            density = positive("density_kg_m3", self.density_kg_m3)
            derived = _sphere_mass(radius, density)
            if self.mass_kg is None:
                mass = derived
            else:
                mass = positive("mass_kg", self.mass_kg)
                if not math.isclose(mass, derived, rel_tol=1e-6):
                    raise ValueError(
                        f"SphereSetup: mass_kg={mass!r} disagrees with radius_m={radius!r} and "
                        f"density_kg_m3={density!r}, which give {derived!r} kg"
                    )
        if not isinstance(self.particle, bool | np.bool_):
            raise ValueError(f"SphereSetup: particle must be a bool, got {self.particle!r}")
        object.__setattr__(self, "radius_m", radius)
        object.__setattr__(self, "density_kg_m3", density)
        object.__setattr__(self, "mass_kg", mass)
        object.__setattr__(self, "inertia_factor", inertia)
        object.__setattr__(self, "particle", bool(self.particle))
        object.__setattr__(self, "description", " ".join(str(self.description).split()))

    @property
    def _mass(self) -> float:
        """`mass_kg`, which `__post_init__` always sets (from radius and density if not given)."""
        assert self.mass_kg is not None
        return self.mass_kg

    @property
    def inertia_kg_m2(self) -> float:
        """Moment of inertia about a diameter, `inertia_factor * mass_kg * radius_m**2`."""
        return self.inertia_factor * self._mass * self.radius_m**2

    def summary(self) -> str:
        """One line: the body's numbers (without the description).

        **Returns:**

        A string such as `solid sphere, radius 2.5 mm, density 4000 kg/m^3, mass 0.2618 g, J = 0.4 m
        r^2`.
        """
        if self.particle:
            kind = "particle (no rotation)"
        elif math.isclose(self.inertia_factor, SOLID_SPHERE):
            kind = "solid sphere"
        else:
            kind = "sphere"
        parts = [
            kind,
            f"radius {self.radius_m * 1e3:.6g} mm",
            f"density {self.density_kg_m3:.6g} kg/m^3",
            f"mass {self._mass * 1e3:.4g} g",
        ]
        if not self.particle:
            parts.append(f"J = {self.inertia_factor:.6g} m r^2")
        return ", ".join(parts)

    def to_setup_line(self) -> str:
        """The machine-readable `# setup:` line that [`load_csv`][] reads back to this set-up.

        **Returns:**

        The line, without a trailing newline.
        """
        text = (
            f"# setup: radius_m={self.radius_m!r}, density_kg_m3={self.density_kg_m3!r}, "
            f"inertia_factor={self.inertia_factor!r}, particle={str(self.particle).lower()}"
        )
        if self.description:
            text += f", description={self.description}"
        return text


def _default_setup(file: str) -> SphereSetup:
    return SphereSetup(
        radius_m=0.01,
        density_kg_m3=_STEEL_DENSITY,
        description=(
            f"set-up not stated in {file}: assumed a solid steel sphere, radius 1 cm, density "
            "7800 kg/m^3"
        ),
    )


def _readonly(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Dataset:
    """Measured rebound values: one entry per measurement, in the order of the file.

    A frozen dataclass of equal-length 1-D numpy arrays (made read-only). Equality is identity;
    compare with [`Dataset.to_rows`][] when the contents matter.

    **Arguments:**

    - `name`: a short name (`"kharaz2001"`, or the file's stem).
    - `angle_deg`: float64 array, angle of the approach velocity from the surface normal, degrees.
    - `speed_m_s`: float64 array, approach speed of the centre, m/s.
    - `quantity`: str array, each entry one of [`QUANTITIES`][].
    - `value`: float64 array, the measured values.
    - `setup`: the body, a [`SphereSetup`][].
    - `source`: where the data come from (the file's `Source:` comment lines).
    - `path`: the file it was read from, or `None`.
    - `notes`: all comment lines of the file, without the leading `#`, one a line.
    """

    name: str
    angle_deg: np.ndarray
    speed_m_s: np.ndarray
    quantity: np.ndarray
    value: np.ndarray
    setup: SphereSetup
    source: str = ""
    path: Path | None = None
    notes: str = dataclasses.field(default="", repr=False)

    def __post_init__(self):
        angle = _readonly(np.array(self.angle_deg, dtype=np.float64, copy=True))
        speed = _readonly(np.array(self.speed_m_s, dtype=np.float64, copy=True))
        value = _readonly(np.array(self.value, dtype=np.float64, copy=True))
        quantity = _readonly(np.array(self.quantity, dtype=str, copy=True))
        arrays = {"angle_deg": angle, "speed_m_s": speed, "quantity": quantity, "value": value}
        for key, array in arrays.items():
            if array.ndim != 1:
                raise ValueError(f"Dataset: {key} must be 1-D, got shape {array.shape}")
        lengths = {key: len(array) for key, array in arrays.items()}
        if len(set(lengths.values())) != 1:
            raise ValueError(f"Dataset: arrays differ in length: {lengths}")
        unknown = sorted(set(quantity.tolist()) - set(QUANTITIES))
        if unknown:
            expected = ", ".join(QUANTITIES)
            raise ValueError(
                f"Dataset: unknown quantity {unknown[0]!r} (expected one of {expected})"
            )
        if not isinstance(self.setup, SphereSetup):
            raise ValueError(
                f"Dataset: setup must be a SphereSetup, got {type(self.setup).__name__}"
            )
        for key, array in arrays.items():
            object.__setattr__(self, key, array)
        if self.path is not None:
            object.__setattr__(self, "path", Path(self.path))

    def __len__(self) -> int:
        return len(self.value)

    def quantities(self) -> tuple[str, ...]:
        """The quantities present, in [`QUANTITIES`][] order.

        **Returns:**

        A tuple of quantity names.
        """
        present = set(self.quantity.tolist())
        return tuple(q for q in QUANTITIES if q in present)

    def select(
        self,
        quantity: str | Iterable[str] | None = None,
        min_angle: float | None = None,
        max_angle: float | None = None,
    ) -> Dataset:
        """The measurements of the given quantities within an angle range.

        **Arguments:**

        - `quantity`: a quantity name, several names, or `None` for all.
        - `min_angle`, `max_angle`: inclusive bounds on `angle_deg`, degrees; `None` for no bound.

        **Returns:**

        A new `Dataset` (same name, set-up and source) holding the selected rows in their original
        order; it may be empty.

        Raises `ValueError` on a name not in [`QUANTITIES`][].
        """
        keep = np.ones(len(self), dtype=bool)
        if quantity is not None:
            wanted = (quantity,) if isinstance(quantity, str) else tuple(quantity)
            unknown = [q for q in wanted if q not in QUANTITIES]
            if unknown:
                raise ValueError(
                    f"unknown quantity {unknown[0]!r} (expected one of {', '.join(QUANTITIES)})"
                )
            keep &= np.isin(self.quantity, wanted)
        if min_angle is not None:
            keep &= self.angle_deg >= min_angle
        if max_angle is not None:
            keep &= self.angle_deg <= max_angle
        return dataclasses.replace(
            self,
            angle_deg=self.angle_deg[keep],
            speed_m_s=self.speed_m_s[keep],
            quantity=self.quantity[keep],
            value=self.value[keep],
        )

    def with_setup(self, setup: SphereSetup) -> Dataset:
        """The same measurements with another set-up.

        **Arguments:**

        - `setup`: the new [`SphereSetup`][].

        **Returns:**

        A new `Dataset`.
        """
        return dataclasses.replace(self, setup=setup)

    def to_rows(self) -> list[tuple[float, float, str, float]]:
        """The measurements as plain Python rows.

        **Returns:**

        A list of `(angle_deg, speed_m_s, quantity, value)` tuples, in file order.
        """
        return [
            (float(a), float(s), str(q), float(v))
            for a, s, q, v in zip(
                self.angle_deg, self.speed_m_s, self.quantity, self.value, strict=True
            )
        ]

    def to_csv(self) -> str:
        """The data set as the text of a data file that [`load_csv`][] reads back unchanged.

        **Returns:**

        The file's text: the comment lines (source and set-up) then the header and the rows.
        """
        lines = [f"# {self.name}"]
        lines += [f"# Source: {line}" for line in self.source.splitlines()[:1]]
        lines += [f"#   {line}" for line in self.source.splitlines()[1:]]
        lines.append(self.setup.to_setup_line())
        lines.append(",".join(COLUMNS))
        lines += [f"{a!r},{s!r},{q},{v!r}" for a, s, q, v in self.to_rows()]
        return "\n".join(lines) + "\n"

    def describe(self) -> str:
        """A short human-readable summary.

        **Returns:**

        Several lines: name and size, source, set-up, speeds, and each quantity with its count and
        angle range.
        """
        lines = [f"{self.name}: {len(self)} points" + (f" ({self.path})" if self.path else "")]
        source = self.source.splitlines() or ["(not stated)"]
        lines.append(f"  source: {source[0]}")
        lines += [f"          {line}" for line in source[1:]]
        lines.append(f"  set-up: {self.setup.summary()}")
        if self.setup.description:
            lines.append(f"          {self.setup.description}")
        if len(self):
            speeds = np.unique(self.speed_m_s)
            shown = ", ".join(f"{s:.6g}" for s in speeds[:6]) + (", ..." if len(speeds) > 6 else "")
            lines.append(f"  speeds: {shown} m/s")
        lines.append("  quantities:")
        for q in self.quantities():
            angles = self.angle_deg[self.quantity == q]
            lines.append(
                f"    {q:<20} {len(angles):>4} points, angle {angles.min():.4g} to "
                f"{angles.max():.4g} deg"
            )
        if not self.quantities():
            lines.append("    (none)")
        return "\n".join(lines)


# ------------------------------------------------------------------------------------------ parsing

_SETUP_LINE = re.compile(r"^#\s*setup\s*:(.*)$")
_SETUP_KEY = re.compile(r"\s*([A-Za-z_][A-Za-z0-9_]*)\s*=\s*")
_NUMERIC_SETUP_KEYS = ("radius_m", "density_kg_m3", "mass_kg", "inertia_factor")


def _setup_number(text: str) -> float:
    text = text.strip()
    if "/" in text:
        return float(Fraction(text))
    return float(text)


def _parse_setup_fields(body: str, file: str, line: int, into: dict) -> None:
    pos = 0
    if not body.strip():
        raise DataError(file, line, "empty '# setup:' line")
    while pos < len(body):
        match = _SETUP_KEY.match(body, pos)
        if match is None:
            raise DataError(
                file,
                line,
                f"malformed '# setup:' line near {body[pos:].strip()!r} (expected key=value)",
            )
        key = match.group(1)
        pos = match.end()
        if key == "description":
            raw, pos = body[pos:].strip(), len(body)
        else:
            end = body.find(",", pos)
            end = len(body) if end < 0 else end
            raw, pos = body[pos:end].strip(), end + 1
        if key in into:
            raise DataError(file, line, f"setup key {key!r} given twice")
        if key in _NUMERIC_SETUP_KEYS:
            try:
                number = _setup_number(raw)
            except (ValueError, ZeroDivisionError):
                raise DataError(file, line, f"setup {key} is not a number: {raw!r}") from None
            if not (math.isfinite(number) and number > 0):
                raise DataError(file, line, f"setup {key} must be finite and > 0, got {raw!r}")
            into[key] = (number, line)
        elif key == "particle":
            flag = raw.lower()
            if flag not in ("true", "false"):
                raise DataError(file, line, f"setup particle must be true or false, got {raw!r}")
            into[key] = (flag == "true", line)
        elif key == "description":
            into[key] = (raw, line)
        else:
            raise DataError(
                file,
                line,
                f"unknown setup key {key!r} (expected one of "
                f"{', '.join((*_NUMERIC_SETUP_KEYS, 'particle', 'description'))})",
            )


def _build_setup(fields: dict, file: str) -> SphereSetup:
    first_line = min(line for _, line in fields.values())
    if "radius_m" not in fields:
        raise DataError(file, first_line, "setup lacks radius_m")
    if "density_kg_m3" not in fields and "mass_kg" not in fields:
        raise DataError(file, first_line, "setup needs density_kg_m3 or mass_kg")
    kwargs = {key: value for key, (value, _) in fields.items()}
    kwargs.setdefault("density_kg_m3", None)
    try:
        return SphereSetup(**kwargs)
    except ValueError as error:
        raise DataError(file, first_line, str(error).removeprefix("SphereSetup: ")) from None


def _extract_source(comments: list[tuple[str, bool]]) -> str:
    """The `Source:` paragraph: its line and the indented continuation lines after it."""
    lines: list[str] = []
    for raw, in_header in comments:
        text = raw.strip()
        if not lines:
            if in_header and text.lower().startswith("source:"):
                lines.append(text[len("source:") :].strip())
        elif raw.startswith("  ") and text:
            lines.append(text)
        else:
            break
    if not lines:  # no Source: line: fall back to the header's comments
        lines = [raw.strip() for raw, in_header in comments if in_header and raw.strip()]
    return "\n".join(line for line in lines if line)


def _field_number(text: str, column: str, file: str, line: int) -> float:
    try:
        number = float(text)
    except ValueError:
        raise DataError(file, line, f"{column} is not a number: {text!r}") from None
    if not math.isfinite(number):
        raise DataError(file, line, f"{column} is not finite: {text!r}")
    return number


def _check_header(fields: list[str], file: str, line: int) -> None:
    if fields == list(COLUMNS):
        return
    expected = ",".join(COLUMNS)
    for column in COLUMNS:
        if column not in fields:
            raise DataError(
                file, line, f"header row: missing column {column!r} (expected {expected})"
            )
    for column in fields:
        if column not in COLUMNS:
            raise DataError(
                file, line, f"header row: unexpected column {column!r} (expected {expected})"
            )
    if len(fields) != len(set(fields)):
        duplicate = next(c for c in fields if fields.count(c) > 1)
        raise DataError(
            file, line, f"header row: duplicate column {duplicate!r} (expected {expected})"
        )
    raise DataError(
        file, line, f"header row: columns out of order: {','.join(fields)} (expected {expected})"
    )


def _parse(
    text: str, file: str, *, path: Path | None, setup: SphereSetup | None, name: str
) -> Dataset:
    comments: list[tuple[str, bool]] = []  # (text after '#', before the header row?)
    setup_fields: dict = {}
    header_line: int | None = None
    angles: list[float] = []
    speeds: list[float] = []
    quantities: list[str] = []
    values: list[float] = []
    lines: list[int] = []
    known = set(QUANTITIES)

    # Split on "\n" only, so that line numbers match an editor's (str.splitlines also splits on
    # form feeds and Unicode separators).
    for number, raw in enumerate(text.split("\n"), start=1):
        line = raw.rstrip("\r")
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            match = _SETUP_LINE.match(stripped)
            if match is not None:
                _parse_setup_fields(match.group(1), file, number, setup_fields)
            else:
                comments.append((stripped[1:], header_line is None))
            continue
        fields = [field.strip() for field in line.split(",")]
        if header_line is None:
            _check_header(fields, file, number)
            header_line = number
            continue
        if len(fields) != len(COLUMNS):
            raise DataError(
                file, number, f"wrong number of fields: expected {len(COLUMNS)}, got {len(fields)}"
            )
        angle_text, speed_text, quantity, value_text = fields
        angle = _field_number(angle_text, "angle_deg", file, number)
        if not 0.0 <= angle < 90.0:
            raise DataError(
                file,
                number,
                f"angle_deg {angle_text} is outside [0, 90)"
                + (
                    ": at 90 degrees (grazing) there is no impact and nothing to measure"
                    if angle == 90.0
                    else " (the angle of the approach velocity from the normal, degrees)"
                ),
            )
        speed = _field_number(speed_text, "speed_m_s", file, number)
        if not speed > 0.0:
            raise DataError(
                file,
                number,
                f"speed_m_s must be > 0, got {speed_text}"
                + (": at speed 0 there is no impact and nothing to measure" if speed == 0 else ""),
            )
        if quantity not in known:
            raise DataError(
                file,
                number,
                f"unknown quantity {quantity!r} (expected one of {', '.join(QUANTITIES)})",
            )
        value = _field_number(value_text, "value", file, number)
        problem = _absurd(quantity, value, speed)
        if problem is not None:
            raise DataError(file, number, problem)
        lines.append(number)
        angles.append(angle)
        speeds.append(speed)
        quantities.append(quantity)
        values.append(value)

    if header_line is None:
        last = max(1, len(text.removesuffix("\n").split("\n")))
        raise DataError(
            file,
            last,
            f"empty file: no header row (expected {','.join(COLUMNS)}) and no data rows "
            "before the end of the file",
        )
    if not values:
        raise DataError(file, header_line, "no data rows after the header row")
    if setup is None:
        setup = _build_setup(setup_fields, file) if setup_fields else _default_setup(file)
    for _, idx, problem in _implausible(np.array(quantities, dtype=str), np.array(values)):
        more = f" (and {idx.size - 1} more lines)" if idx.size > 1 else ""
        warnings.warn(f"{file}, line {lines[idx[0]]}{more}: {problem}", DataWarning, stacklevel=4)
    return Dataset(
        name=name,
        angle_deg=np.array(angles),
        speed_m_s=np.array(speeds),
        quantity=np.array(quantities, dtype=str),
        value=np.array(values),
        setup=setup,
        source=_extract_source(comments),
        path=path,
        notes="\n".join(raw.strip() for raw, _ in comments),
    )


def _decode(data: bytes, file: str) -> str:
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        line = data[: error.start].count(b"\n") + 1
        raise DataError(file, line, f"not valid UTF-8 text ({error.reason})") from None


def load_csv(
    path: str | os.PathLike, *, setup: SphereSetup | None = None, name: str | None = None
) -> Dataset:
    """Read and validate a data file.

    **Arguments:**

    - `path`: the CSV file, in the layout described in this module: comment lines starting with `#`
      and blank lines anywhere, then the header row `angle_deg,speed_m_s,quantity,value` (exactly
      these columns, in this order), then one measurement a row.
    - `setup`: the body; `None` reads it from a `# setup:` comment line, and without one assumes a
      solid steel sphere of radius 1 cm, density 7800 kg/m^3, and says so in the set-up's
      description.
    - `name`: the data set's name; `None` uses the file's stem.

    **Returns:**

    A [`Dataset`][] holding every row of the file, in order.

    Raises [`DataError`][] (naming the file, the line and the problem) on: a missing, unexpected,
    duplicated or misplaced column in the header row; a row with the wrong number of fields; an
    unknown quantity; a non-numeric or non-finite angle, speed or value; an angle outside `[0, 90)`;
    a speed `<= 0` (90 degrees and speed 0 are no impact: nothing to measure); an absurd magnitude
    (a value beyond [`PLAUSIBLE`][]'s limit for its quantity, e.g. a ratio above 1000, or a speed
    above 1e5 m/s); a malformed `# setup:` line; a file with no header row or no data rows.
    Raises `FileNotFoundError` when the file does not exist. Warns ([`DataWarning`][], naming the
    file and line) about values implausible for their quantity: a COR above 1.5, a rebound angle
    outside [-90, 90], values that look like percentages.
    """
    path = Path(path)
    file = str(path)
    text = _decode(path.read_bytes(), file)
    return _parse(text, file, path=path, setup=setup, name=path.stem if name is None else name)


# ------------------------------------------------------------------------------- built-in data sets

_BUILTIN_FILES: dict[str, str] = {
    "kharaz2001": "kharaz2001_alumina_on_glass.csv",
    "vinogradov1981": "vinogradov1981_steel_sphere.csv",
    "lavendel1966": "lavendel1966.csv",
}

DATASETS: tuple[str, ...] = tuple(_BUILTIN_FILES)
"""The names of the built-in data sets, for [`load_dataset`][].

- `kharaz2001`: Kharaz, Gorham & Salman (2001), 5 mm alumina sphere on glass at 3.9 m/s: 24 points
  of `tangential_cor`, `rebound_spin_rad_s` and `rebound_angle_deg` against impact angle.
- `vinogradov1981`: Vinogradov et al. (1981) via Ivanov (1991), 1 mm steel sphere on steel at 10
  m/s: `loss_coefficient` at 0, 45 and 75 degrees.
- `lavendel1966`: Lavendel & Subach (1966) via Ivanov (1991): `normal_cor` at normal speed 1 m/s and
  tangential speed 0 and 5 m/s. The body is not stated; only `normal_cor` is measured, which for a
  sphere does not depend on its size or density.
"""


def _with_particle(dataset: Dataset, particle: bool | None) -> Dataset:
    if particle is None or bool(particle) == dataset.setup.particle:
        return dataset
    note = (
        "treated as a particle (no rotation)"
        if particle
        else f"treated as a rotating sphere (J = {dataset.setup.inertia_factor:.6g} m r^2)"
    )
    description = "; ".join(filter(None, (dataset.setup.description, note)))
    setup = dataclasses.replace(dataset.setup, particle=bool(particle), description=description)
    return dataset.with_setup(setup)


def load_dataset(name: str, *, particle: bool | None = None) -> Dataset:
    """Load a built-in data set, read from the installed package.

    **Arguments:**

    - `name`: one of [`DATASETS`][].
    - `particle`: `None` keeps the set-up in the file (every built-in one is a rotating solid
      sphere); `True` treats the body as a particle without rotation, which is what Ivanov (1991)
      does with `vinogradov1981`; `False` forces a rotating sphere.

    **Returns:**

    A [`Dataset`][] with `path` set to the package file where there is one on disk.

    Raises `ValueError`, listing the available names, on an unknown name.
    """
    if name not in _BUILTIN_FILES:
        raise ValueError(f"unknown data set {name!r}; available: {', '.join(DATASETS)}")
    filename = _BUILTIN_FILES[name]
    resource = resources.files("jaximpact") / "data" / filename
    path = Path(os.fspath(resource)) if isinstance(resource, os.PathLike) else None
    dataset = _parse(
        _decode(resource.read_bytes(), filename), filename, path=path, setup=None, name=name
    )
    return _with_particle(dataset, particle)


def resolve_dataset(name_or_path: str | os.PathLike, *, particle: bool | None = None) -> Dataset:
    """A built-in data set by name, or a data file by path (as the command line takes them).

    **Arguments:**

    - `name_or_path`: a name in [`DATASETS`][], or the path of a CSV file. A string is taken as a
      name first; a `pathlib.Path` is always a path.
    - `particle`: as in [`load_dataset`][]; applied to a file's set-up too.

    **Returns:**

    A [`Dataset`][].

    Raises `ValueError` when the string is neither a built-in name nor an existing file, and
    [`DataError`][] when the file is malformed.
    """
    if isinstance(name_or_path, str) and name_or_path in _BUILTIN_FILES:
        return load_dataset(name_or_path, particle=particle)
    path = Path(name_or_path)
    if not path.is_file():
        raise ValueError(
            f"{os.fspath(name_or_path)!r} is neither a built-in data set ({', '.join(DATASETS)}) "
            "nor an existing file"
        )
    return _with_particle(load_csv(path), particle)
