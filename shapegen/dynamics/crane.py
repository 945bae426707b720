"""The crane payload's parameter set: hoisting length, offset R, container and spreader.

Symbols follow the paper (§2.2, Table 1): ℓ hoisting length, R distance from the spreader
suspension point A to the container centre of mass C, m container mass, m_s spreader mass,
a container height, d container width along the trolley travel, g gravity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from shapegen.errors import UserError, as_number

# The paper's Panamax quay crane (interfaces.md, "The default crane").
DEFAULT_CONTAINER_MASS_KG = 22000.0
DEFAULT_SPREADER_MASS_KG = 6000.0
DEFAULT_CONTAINER_HEIGHT_M = 2.591
DEFAULT_CONTAINER_WIDTH_M = 2.438
DEFAULT_G = 9.81
DEFAULT_LENGTH_RANGE_M = (10.0, 30.0)
DEFAULT_OFFSET_RANGE_M = (1.295, 3.295)
DEFAULT_TROLLEY_SPEED_M_S = 2.0
DEFAULT_DISTANCE_M = 16.0
# Rope geometry in the plane of motion (§2.4, eq. 14): w between the two rope attachments on the
# spreader bar, d between the two rope sheaves on the trolley. Default: both equal to the ISO 668
# container width along the travel (2.438 m), i.e. parallel ropes. Source: the spreader frame
# spans the container's footprint, and the paper's Simscape model (§2.4, Figure 6) hangs the
# spreader from ONE revolute joint at the trolley followed by a rigid link: a parallelogram of
# ropes is the reeving that reproduces that model (the spreader translates on a circle of
# radius L), so the default crane means the same thing in every model. A splayed
# (trapezoidal, anti-sway) reeving is set with the two keys, e.g. d = 4 m, w = 2.438 m.
DEFAULT_ROPE_SPACING_M = 2.438
# The paper's R range starts at 1.295 m = a/2 with a rounded to 2.59 m; with the ISO height
# 2.591 m that is 0.5 mm "inside" the container. Geometry is not known to better than a
# millimetre, so R may undercut a/2 by that much before it is called impossible.
R_ROUNDING_TOLERANCE_M = 1e-3


def _positive_finite(name: str, value: float) -> float:
    v = as_number(name, value)
    if not math.isfinite(v) or v <= 0.0:
        raise UserError(f"{name}: must be a positive finite number, got {value!r}", param=name)
    return v


@dataclass(frozen=True)
class CraneParameters:
    """Validated payload parameters (SI units).

    Parameters
    ----------
    hoisting_length_m : ℓ, trolley suspension point O to spreader joint A.
    offset_m : R, spreader joint A to container centre of mass C. Must be ≥ a/2: a smaller R
        would put the container's top above the spreader joint.
    container_mass_kg, spreader_mass_kg : m and m_s.
    container_height_m, container_width_m : a and d (d along the trolley travel).
    g : gravitational acceleration.
    """

    hoisting_length_m: float = 30.0
    offset_m: float = 1.5
    container_mass_kg: float = DEFAULT_CONTAINER_MASS_KG
    spreader_mass_kg: float = DEFAULT_SPREADER_MASS_KG
    container_height_m: float = DEFAULT_CONTAINER_HEIGHT_M
    container_width_m: float = DEFAULT_CONTAINER_WIDTH_M
    g: float = DEFAULT_G
    spreader_rope_spacing_m: float = DEFAULT_ROPE_SPACING_M
    trolley_rope_spacing_m: float = DEFAULT_ROPE_SPACING_M

    # The fields that must be positive; errors name the field (the CLI names its option).
    POSITIVE_FIELDS = ("hoisting_length_m", "offset_m", "container_mass_kg", "spreader_mass_kg",
                       "container_height_m", "container_width_m", "g", "spreader_rope_spacing_m",
                       "trolley_rope_spacing_m")

    def __post_init__(self) -> None:
        for field in self.POSITIVE_FIELDS:
            object.__setattr__(self, field, _positive_finite(field, getattr(self, field)))
        if self.offset_m < 0.5 * self.container_height_m - R_ROUNDING_TOLERANCE_M:
            raise UserError(
                f"offset_m: R = {self.offset_m:g} m is below half the container height "
                f"({0.5 * self.container_height_m:g} m); the container's top would be above the spreader joint", param="offset_m")

    # Derived quantities named as in the paper.
    @property
    def container_inertia_kgm2(self) -> float:
        """I_C = m (a² + d²) / 12 (eq. 5)."""
        a, d = self.container_height_m, self.container_width_m
        return self.container_mass_kg * (a * a + d * d) / 12.0

    @property
    def spreader_inertia_kgm2(self) -> float:
        """I_s = m_s d²/12: the spreader as a uniform frame as wide as the container along the
        travel (it spans the container's top). Only the rope models (``masoud*``) use it; the
        double pendulum's spreader is a point mass at A."""
        return self.spreader_mass_kg * self.container_width_m ** 2 / 12.0

    @property
    def rope_splay_m(self) -> float:
        """(d − w)/2: horizontal offset of each rope between trolley and spreader at rest."""
        return 0.5 * (self.trolley_rope_spacing_m - self.spreader_rope_spacing_m)

    @property
    def rho(self) -> float:
        """ρ = ℓ / R."""
        return self.hoisting_length_m / self.offset_m

    @property
    def mu(self) -> float:
        """μ = m_s / m."""
        return self.spreader_mass_kg / self.container_mass_kg

    @property
    def j_c(self) -> float:
        """J_C = I_C / (m R²)."""
        return self.container_inertia_kgm2 / (self.container_mass_kg * self.offset_m ** 2)

    @property
    def gap_m(self) -> float:
        """h_gap = R − a/2, clearance between spreader joint and container top (§2.4)."""
        return self.offset_m - 0.5 * self.container_height_m

    def with_geometry(self, hoisting_length_m: float, offset_m: float) -> "CraneParameters":
        return replace(self, hoisting_length_m=hoisting_length_m, offset_m=offset_m)
