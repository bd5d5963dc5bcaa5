"""What a ROS 2 bag import needs of every message: the joint mapping, the stamps, the decoding.

The mapping (``JointMap``) says which joints of the messages are the contract's q1, q2, q3 and
how a joint's reading becomes the contract's angle and torque on the arm side:

    q_i   = s_i * u_a * position / N + o_i        (rad)
    qd_i  = s_i * u_a * velocity / N              (rad/s)
    tau_i = s_i * u_t * effort * N                (N m)

with the sign s_i (+1 or -1), the offset o_i (rad, arm side), the gear ratio N (motor side to
arm side) and the unit factors u_a (rad or deg) and u_t (Nm, mNm or kNm) of
``estimation.measurement``. A reference angle is mapped as an angle.

Stamps are integers of nanoseconds (``stamp_ns``) and are written as exact decimal text
(``seconds_text``): a Unix-epoch stamp loses nothing. Messages are decoded by ``Decoder``,
which tries the bag's own definition of the type first, then ROS 2 Humble's, then any other
layout it is given, and keeps the first that decodes the first message whole.

The ``rosbags`` library is imported inside the functions that need it: the rest of deltabench
runs without it (``pip install 'deltabench[ros]'``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

from .measurement import ANGLE_UNITS, TORQUE_UNITS

NS = 1_000_000_000


class BagImportError(ValueError):
    """A bag the import refuses: the message names the file, the topic, the field and the problem."""


def require_rosbags() -> None:
    """Refuse in one line when the ``rosbags`` library is not installed."""
    try:
        import rosbags.highlevel  # noqa: F401
    except ImportError:
        raise BagImportError("reading ROS 2 bags needs the rosbags library: pip install 'deltabench[ros]' "
                             "(or pip install rosbags)") from None


@dataclass(frozen=True)
class JointMap:
    """The three joints of the messages that are q1, q2, q3, and how their readings convert."""

    names: tuple[str, ...]
    signs: tuple[float, ...] = (1.0, 1.0, 1.0)
    offsets: tuple[float, ...] = (0.0, 0.0, 0.0)
    gear_ratio: float = 1.0
    angle_unit: str = "rad"
    torque_unit: str = "Nm"

    def __post_init__(self):
        for key in ("names", "signs", "offsets"):
            if len(getattr(self, key)) != 3:
                raise BagImportError(f"joints: {key} must give 3 values (q1, q2, q3), got {list(getattr(self, key))}")
        if len(set(self.names)) != 3 or not all(self.names):
            raise BagImportError(f"joints: three different joint names are needed, got {list(self.names)}")
        if any(s not in (1, -1) for s in self.signs):
            raise BagImportError(f"joints: each sign must be 1 or -1, got {list(self.signs)}")
        if not all(math.isfinite(o) for o in self.offsets):
            raise BagImportError(f"joints: offsets must be finite numbers of rad, got {list(self.offsets)}")
        if not (math.isfinite(self.gear_ratio) and self.gear_ratio > 0):
            raise BagImportError(f"joints: the gear ratio must be a positive number, got {self.gear_ratio}")
        if self.angle_unit not in ANGLE_UNITS:
            raise BagImportError(f"joints: angle unit {self.angle_unit!r}: use one of {', '.join(ANGLE_UNITS)}")
        if self.torque_unit not in TORQUE_UNITS:
            raise BagImportError(f"joints: torque unit {self.torque_unit!r}: use one of {', '.join(TORQUE_UNITS)}")

    @cached_property
    def angle_scale(self) -> tuple[float, ...]:
        """Arm-side rad per unit of a message's position, joint by joint (sign included)."""
        ka = ANGLE_UNITS[self.angle_unit]
        return tuple(s * ka / self.gear_ratio for s in self.signs)

    @cached_property
    def torque_scale(self) -> tuple[float, ...]:
        """Arm-side N m per unit of a message's effort, joint by joint (sign included)."""
        kt = TORQUE_UNITS[self.torque_unit]
        return tuple(s * kt * self.gear_ratio for s in self.signs)

    def indices(self, names, where: str) -> tuple[int, int, int]:
        """Where q1, q2, q3 are in a message's list of joint names."""
        have = list(names)
        missing = [n for n in self.names if n not in have]
        if missing:
            raise BagImportError(f"{where}: no joint named {', '.join(map(repr, missing))}; the message has "
                                 f"{', '.join(map(repr, have)) or 'no joint names'}")
        i, j, k = (have.index(n) for n in self.names)
        return i, j, k

    def describe(self) -> str:
        """The mapping in words, for the sidecar's notes."""
        joints = ", ".join(f"q{i + 1} = {s:+g} x '{n}'" for i, (n, s) in enumerate(zip(self.names, self.signs)))
        text = f"joints {joints}"
        if any(self.offsets):
            text += f", offsets {', '.join(f'{o:g}' for o in self.offsets)} rad added on the arm side"
        if self.gear_ratio != 1.0:
            text += (f"; gear ratio {self.gear_ratio:g} (arm angle = motor angle / {self.gear_ratio:g}, "
                     f"arm torque = motor torque x {self.gear_ratio:g})")
        if self.angle_unit != "rad":
            text += f"; angles converted from {self.angle_unit} to rad"
        if self.torque_unit != "Nm":
            text += f"; torques converted from {self.torque_unit} to N m"
        return text


def stamp_ns(stamp, where: str) -> int:
    """A builtin_interfaces Time or Duration as integer nanoseconds."""
    sec, nsec = int(stamp.sec), int(stamp.nanosec)
    if not 0 <= nsec < NS:
        raise BagImportError(f"{where}: nanosec {nsec} is not below 1e9")
    return sec * NS + nsec


def seconds_text(ns: int) -> str:
    """Integer nanoseconds as exact decimal seconds, ``sec.nanosec``."""
    sign = "-" if ns < 0 else ""
    sec, nsec = divmod(abs(ns), NS)
    return f"{sign}{sec}.{nsec:09d}"


BAGS_OWN = "the bag's definition"


class Decoder:
    """Decodes one message type of a bag, from the first of its candidate definitions that
    reads the first message whole (a layout that does not fit raises or leaves bytes over)."""

    def __init__(self, reader, msgtype: str, layouts: dict[str, str] | None = None):
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self.msgtype = msgtype
        self.stores: list[tuple[str, Any]] = []
        carried = any(c.msgtype == msgtype and c.msgdef.format.name != "NONE" for c in reader.connections)
        if carried and msgtype in reader.typestore.fielddefs:
            self.stores.append((BAGS_OWN, reader.typestore))
        humble = get_typestore(Stores.ROS2_HUMBLE)
        if msgtype in humble.fielddefs:
            self.stores.append(("the ROS 2 Humble definition", humble))
        for label, text in (layouts or {}).items():
            store = get_typestore(Stores.ROS2_HUMBLE)
            store.register(get_types_from_msg(text, msgtype))
            self.stores.append((label, store))
        self.label: str | None = None
        self.store: Any = None

    def __call__(self, raw, where: str) -> Any:
        if self.store is not None:
            try:
                return self.store.deserialize_cdr(raw, self.msgtype)
            except Exception as exc:  # noqa: BLE001 - rosbags raises struct, assertion or serde errors
                raise BagImportError(f"{where}: cannot decode as {self.msgtype} ({self.label}): {exc}") from None
        tried = []
        for label, store in self.stores:
            try:
                msg = store.deserialize_cdr(raw, self.msgtype)
            except Exception as exc:  # noqa: BLE001 - a layout that does not fit: try the next
                tried.append(f"{label}: {type(exc).__name__}")
                continue
            self.label, self.store = label, store
            return msg
        raise BagImportError(f"{where}: cannot decode as {self.msgtype}: the bag carries no definition of it that "
                             f"reads its messages ({'; '.join(tried) or 'no definition known'})")
