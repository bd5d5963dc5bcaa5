"""Delta-robot geometry of docs/conventions.md: the D3S-800's dimensions, written once here,
and any other Clavel delta's read from a robot file (robot_file.py)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .layout import FIRST_ARM, FIRST_FOREARM, FIRST_ROD, N_BODIES, PLATFORM, RODS_SLOT  # noqa: F401 - re-exported

GRAVITY = np.array([0.0, 0.0, -9.81])
N_CHAINS = 3

# Body indexing shared by every engine (layout.py): 3 arms, 6 forearms (chain i, side j),
# 6 rods (chain i, upper/lower), 1 platform.
KINDS = ("arm", "forearm", "rod", "platform")
LENGTHS = ("R", "L_arm", "L_forearm", "w", "r", "s")  # a geometry's lengths, in kernel_array's order
assert RODS_SLOT == len(LENGTHS)  # kernel_array: the lengths, then the rods flag


def arm_index(i: int) -> int:
    return FIRST_ARM + i


def forearm_index(i: int, j: int) -> int:
    return FIRST_FOREARM + 2 * i + j


def rod_index(i: int, lower: int) -> int:
    return FIRST_ROD + 2 * i + lower


BODY_KIND = np.array([0] * (FIRST_FOREARM - FIRST_ARM) + [1] * (FIRST_ROD - FIRST_FOREARM)
                     + [2] * (PLATFORM - FIRST_ROD) + [3], dtype=np.int64)
BODY_NAMES = tuple(
    [f"arm{i + 1}" for i in range(3)]
    + [f"forearm{i + 1}{'ab'[j]}" for i in range(3) for j in range(2)]
    + [f"rod{i + 1}_{'upper' if k == 0 else 'lower'}" for i in range(3) for k in range(2)]
    + ["platform"]
)


@dataclass(frozen=True)
class Geometry:
    """Dimensions in metres; see docs/conventions.md for what each one measures."""

    R: float = 0.125  # base radius, motor joints (paper)
    L_arm: float = 0.370  # motor axis to elbow centre (paper)
    L_forearm: float = 0.960  # ball centre to ball centre (paper)
    w: float = 0.095  # spacing of the two forearms of a chain = rod length (paper)
    r: float = 0.062  # platform radius (paper)
    s: float = 0.050  # rod joint distance from the ball centres along the forearm (assumed)
    home: tuple[float, float, float] = (0.0, 0.0, -0.847)  # platform centre at home (paper)
    azimuth_deg: tuple[float, float, float] = field(default=(0.0, 120.0, 240.0))
    # False: no connecting rods (forearm pairs held by springs or nothing). Each forearm then
    # spins freely about its ball-to-ball axis, which no force turns when its mass is
    # symmetric about that axis (description.py refuses a forearm that is not); w is still
    # the spacing of a chain's two forearms and s is unused.
    rods: bool = True

    def __post_init__(self) -> None:
        for name in LENGTHS:
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"Geometry.{name} must be a positive finite length, got {v!r}")
        for name in ("home", "azimuth_deg"):
            v = getattr(self, name)
            if len(v) != 3 or not np.isfinite(np.asarray(v, float)).all():
                raise ValueError(f"Geometry.{name} must be 3 finite numbers, got {v!r}")
        if not isinstance(self.rods, bool):
            raise ValueError(f"Geometry.rods must be true or false, got {self.rods!r}")
        if self.rods and not 2 * self.s < self.L_forearm:
            raise ValueError(
                f"Geometry.s {self.s} m: the two rods would cross on a {self.L_forearm} m forearm"
            )

    @property
    def phi(self) -> np.ndarray:
        return np.deg2rad(np.asarray(self.azimuth_deg, dtype=float))

    @property
    def e(self) -> np.ndarray:
        """Radial unit vectors e_i, one row per chain."""
        p = self.phi
        return np.stack([np.cos(p), np.sin(p), np.zeros(3)], axis=1)

    @property
    def u(self) -> np.ndarray:
        """Motor axes u_i, one row per chain."""
        p = self.phi
        return np.stack([-np.sin(p), np.cos(p), np.zeros(3)], axis=1)

    @property
    def motor_joints(self) -> np.ndarray:
        return self.R * self.e

    @property
    def kinds(self) -> tuple[str, ...]:
        """The body kinds this robot has (KINDS without the rod for a robot without rods)."""
        return KINDS if self.rods else tuple(k for k in KINDS if k != "rod")

    @property
    def present(self) -> np.ndarray:
        """(N_BODIES,) bool: which of the layout's bodies this robot has (the rod slots of a
        robot without rods hold NaN in every engine's trajectory)."""
        return np.array([KINDS[k] in self.kinds for k in BODY_KIND])

    def body_length(self, kind: str) -> float:
        """The characteristic length of a body kind (m): what a centre-of-mass uncertainty is
        stated against (the platform: its diameter through the lower joints)."""
        return {"arm": self.L_arm, "forearm": self.L_forearm, "rod": self.w, "platform": 2 * self.r}[kind]

    def kernel_array(self) -> np.ndarray:
        """Packed scalars for the compiled kernels: [R, L_arm, L_forearm, w, r, s, rods]."""
        return np.array([*(getattr(self, k) for k in LENGTHS), float(self.rods)])

    @property
    def reach_ratio(self) -> float:
        """Arm plus forearm against the D3S-800's: what the paper scenario's speed and the
        workspace samples scale by, so a robot half the size runs the same motion at half the
        size (exactly 1 for the D3S-800)."""
        return (self.L_arm + self.L_forearm) / (D3S800.L_arm + D3S800.L_forearm)

    @classmethod
    def from_dict(cls, data: dict, where: str = "geometry") -> "Geometry":
        """The inverse of :meth:`to_dict`; a bad length is refused naming ``where`` and the field."""
        if not isinstance(data, dict):
            raise ValueError(f"{where}: must be an object of the fields of a robot file's geometry, got {data!r}")
        unknown = sorted(set(data) - {*LENGTHS, "home", "azimuth_deg", "rods"})
        if unknown:
            raise ValueError(f"{where}: unknown fields {unknown}")

        def number(key, v):
            try:
                return float(v)
            except (TypeError, ValueError):
                raise ValueError(f"{where}.{key}: must be a number, got {v!r}") from None

        def triple(key, v):
            if not isinstance(v, (list, tuple)) or len(v) != 3:
                raise ValueError(f"{where}.{key}: must be 3 numbers, got {v!r}")
            return tuple(number(key, x) for x in v)

        missing = [k for k in (*LENGTHS, "home") if k not in data]
        if missing:
            raise ValueError(f"{where}: missing field {missing[0]!r}")
        lengths = {k: number(k, data[k]) for k in LENGTHS}
        home = triple("home", data["home"])
        azimuth = triple("azimuth_deg", data.get("azimuth_deg", (0.0, 120.0, 240.0)))
        rods = data.get("rods", True)
        if not isinstance(rods, bool):
            raise ValueError(f"{where}.rods: must be true or false, got {rods!r}")
        try:
            return cls(**lengths, home=(home[0], home[1], home[2]), azimuth_deg=(azimuth[0], azimuth[1], azimuth[2]),
                       rods=rods)
        except ValueError as exc:  # "Geometry.<field> ...": said as the file's field
            field_name, _, problem = str(exc).removeprefix("Geometry.").partition(" ")
            raise ValueError(f"{where}.{field_name}: {problem}") from None

    def differences(self, other: "Geometry", template: str = "{key} {mine} against {theirs}") -> str:
        """The fields in which two geometries differ, each with both values: what a refusal says."""
        a, b = self.to_dict(), other.to_dict()
        a.setdefault("rods", True)
        b.setdefault("rods", True)
        return "; ".join(template.format(key=k, mine=a[k], theirs=b[k]) for k in a if a[k] != b[k]) or "the same"

    def to_dict(self) -> dict:
        return {
            "R": self.R, "L_arm": self.L_arm, "L_forearm": self.L_forearm, "w": self.w,
            "r": self.r, "s": self.s, "home": list(self.home),
            "azimuth_deg": list(self.azimuth_deg),
            **({} if self.rods else {"rods": False}),  # stated only without rods: older files stay valid
        }


D3S800 = Geometry()
