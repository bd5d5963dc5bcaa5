"""ROS 2 bags (sqlite3 ``.db3`` and ``.mcap``) to the measurement contract (CSV + JSON sidecar).

``import_bag(bag, csv_path, settings)`` reads the ``sensor_msgs/msg/JointState`` messages of
one topic and writes one CSV line per message, as it reads them: the bag is never held in
memory (each sample's stamp is kept, 8 bytes, to judge the sample rate as the reader will).
A line holds ``t`` from the message's header stamp (not the bag's receive time), relative to
the first sample's and written as exact decimal text (integer nanoseconds: an epoch stamp
loses nothing), the angles, velocities (when the messages have them) and torques of the three
joints that ``JointMap`` names, and the reference angles interpolated from a reference topic
(estimation/rosbag_reference.py). The sidecar then says what the import knows: the sample rate
(when the reader will find the stamps uniform: jitter within a quarter step put on a grid,
gaps aside), the encoder resolution, the PD drive when its gains are given (without them it
has no ``controller``: output error refuses the file, and validate predicts it by inverse
dynamics instead of a closed-loop replay), and in its notes the mapping, the conversions,
what was dropped and the import's peak memory.

The library is ``rosbags`` (pure Python, no ROS installation), imported only here and in the
modules this one uses.
"""

from __future__ import annotations

from array import array
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from deltabench.files import atomic_stream, atomic_write_json
from deltabench.resources import peak_memory_bytes

from . import log_timing
from .measurement import MAX_GAIN, MIN_SAMPLES
from .rosbag_joints import BAGS_OWN, NS, BagImportError, Decoder, JointMap, require_rosbags, seconds_text, stamp_ns
from .rosbag_reference import REFERENCE_TYPES, ReferenceTrack, read_reference

JOINT_STATE = "sensor_msgs/msg/JointState"
TICK = 500  # messages between two progress reports


@dataclass(frozen=True)
class Drive:
    """The PD drive that produced the torques (the sidecar's ``controller``), arm side."""

    kp: tuple[float, ...]
    kd: tuple[float, ...]
    rate_hz: float | None = None
    velocity_cutoff_hz: float | None = None

    def __post_init__(self):
        for key, low in (("kp", "positive"), ("kd", "non-negative")):
            v = getattr(self, key)
            if len(v) != 3:
                raise BagImportError(f"drive: {key} must give 3 gains (joints 1, 2, 3), got {list(v)}")
            if not all((x > 0 if key == "kp" else x >= 0) and x <= MAX_GAIN for x in v):
                raise BagImportError(f"drive: each {key} must be {low} and at most {MAX_GAIN:g}, got {list(v)}")
        for key in ("rate_hz", "velocity_cutoff_hz"):
            v = getattr(self, key)
            if v is not None and not v > 0:
                raise BagImportError(f"drive: {key} must be positive, got {v}")

    def sidecar(self) -> dict:
        ctrl: dict = {"type": "pd", "kp": list(self.kp), "kd": list(self.kd)}
        if self.rate_hz is not None:
            ctrl["rate_hz"] = self.rate_hz
        if self.velocity_cutoff_hz is not None:
            ctrl["velocity_filter"] = {"type": "lowpass1", "cutoff_hz": self.velocity_cutoff_hz}
        return ctrl


@dataclass(frozen=True)
class ImportSettings:
    """What to read and how: the joint topic and mapping, the reference topic, the drive and
    the encoder resolution (counts per revolution of the encoder, on the motor side)."""

    joints: JointMap
    joint_topic: str = "/joint_states"
    qref_topic: str | None = None
    drive: Drive | None = None
    encoder_counts: int | None = None


@dataclass
class ImportResult:
    """What an import wrote and what it found."""

    csv: Path
    sidecar: Path
    meta: dict
    samples: int
    first_stamp: str  # the first sample's header stamp, s, exact: t is relative to it
    duration_s: float
    rate_hz: float | None  # None: the stamps are not uniform
    columns: list[str]
    reference: str | None
    peak_memory_mib: float | None
    notes: list[str] = field(default_factory=list)  # what the summary says besides the counts


def peak_memory_mib() -> float | None:
    """The process's peak resident memory so far (ru_maxrss), MiB; None where unknown."""
    peak = peak_memory_bytes()
    return None if peak is None else peak / 2**20


@contextmanager
def open_bag(path):
    """An open ``rosbags`` AnyReader of a ROS 2 bag: its folder (metadata.yaml), or a storage
    file in it, or (rosbags >= 0.11) a lone ``.db3`` or ``.mcap`` file."""
    require_rosbags()
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    p = Path(path)
    if not p.exists():
        raise BagImportError(f"{path}: no such file or folder")
    if p.is_file() and (p.parent / "metadata.yaml").exists():
        p = p.parent
    try:
        reader = AnyReader([p], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:  # noqa: BLE001 - whatever the storage raises: one line, the file and why
        why = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise BagImportError(f"{path}: cannot open as a ROS 2 bag (a bag folder with metadata.yaml, or its .db3 "
                             f"or .mcap file): {why}") from None
    try:
        if not reader.is2:
            raise BagImportError(f"{path}: a ROS 1 bag; this import reads ROS 2 bags")
        yield reader
    finally:
        reader.close()


def topic_connections(reader, topic: str, types: tuple[str, ...], bag: str, role: str) -> list:
    """The bag's connections of ``topic``, refused unless it exists with one of ``types``."""
    topics = reader.topics
    if topic not in topics:
        have = ", ".join(f"{name} ({info.msgtype})" for name, info in sorted(topics.items()))
        raise BagImportError(f"{bag}: no topic {topic!r} ({role}); the bag has {have or 'no topics'}")
    msgtype = topics[topic].msgtype
    if msgtype not in types:
        raise BagImportError(f"{bag}: topic {topic} ({role}) is a {msgtype}, not a {' or '.join(types)}")
    return [c for c in reader.connections if c.topic == topic]


class Table:
    """The CSV being written, one line a sample, and the samples' stamps (8 bytes each: what
    the sample rate is judged from, as the reader will judge it) and message indices."""

    def __init__(self, f, qd: bool, qref: bool):
        self.f, self.has_qd = f, qd
        self.columns = ["t", "q1", "q2", "q3", *(["qd1", "qd2", "qd3"] if qd else []), "tau1", "tau2", "tau3",
                        *(["qref1", "qref2", "qref3"] if qref else [])]
        f.write(",".join(self.columns) + "\n")
        self.stamps = array("q")
        self.first_message = 0  # samples are the messages from this one on (earlier ones dropped)

    @property
    def n(self) -> int:
        return len(self.stamps)

    @property
    def first(self) -> int:
        return self.stamps[0]

    @property
    def last(self) -> int:
        return self.stamps[-1]

    def add(self, t: int, k: int, values: list[float]) -> None:
        if not self.stamps:
            self.first_message = k
        self.stamps.append(t)
        self.f.write(seconds_text(t - self.stamps[0]) + "," + ",".join(map(repr, values)) + "\n")


def _ticker(progress, total: int):
    if progress is None:
        return None
    done = [0]

    def tick(n: int) -> None:
        done[0] += n
        if done[0] % TICK == 0:
            progress(min(1.0, done[0] / max(total, 1)))

    return tick


def _sample(msg, idx, joints: JointMap, qd: bool, where: str) -> list[float]:
    """The angles, velocities (when ``qd``: the file has them) and torques of one JointState."""
    pos, vel, eff = msg.position, msg.velocity, msg.effort
    top = max(idx)
    if len(pos) <= top:
        raise BagImportError(f"{where}, field position: {len(pos)} values for {len(msg.name)} joint names")
    if len(eff) <= top:
        raise BagImportError(f"{where}, field effort: {len(eff)} values for {len(msg.name)} joint names "
                             "(the drive torques are needed)")
    a, t, o = joints.angle_scale, joints.torque_scale, joints.offsets
    out = [a[i] * float(pos[idx[i]]) + o[i] for i in range(3)]
    if qd:
        if len(vel) <= top:
            raise BagImportError(f"{where}, field velocity: {len(vel)} values for {len(msg.name)} joint names, "
                                 "where the first message had them all")
        out += [a[i] * float(vel[idx[i]]) for i in range(3)]
    return out + [t[i] * float(eff[idx[i]]) for i in range(3)]


def stream_joint_states(reader, settings: ImportSettings, bag: str, f, track: ReferenceTrack | None,
                        tick=None) -> tuple[Table, dict]:
    """Read the joint states one by one and write each as a line of ``f``; returns the table
    and what the notes say: the samples dropped outside the reference ({"before": n,
    "after": n}) and the definition the messages were decoded with ("decoded")."""
    topic = settings.joint_topic
    conns = topic_connections(reader, topic, (JOINT_STATE,), bag, "joint states")
    decode = Decoder(reader, JOINT_STATE)
    table: Table | None = None
    names: list | None = None
    idx: tuple[int, int, int] = (0, 1, 2)
    prev: int | None = None
    dropped: dict = {"before": 0, "after": 0}
    for k, (_, _, raw) in enumerate(reader.messages(connections=conns)):
        where = f"{bag}: topic {topic}, message {k}"
        msg = decode(raw, where)
        if names is None or list(msg.name) != names:
            names = list(msg.name)
            idx = settings.joints.indices(names, f"{where}, field name")
        t = stamp_ns(msg.header.stamp, f"{where}, field header.stamp")
        if prev is not None and t <= prev:
            raise BagImportError(f"{where}, field header.stamp: {seconds_text(t)} s is not after the message "
                                 f"before it ({seconds_text(prev)} s)")
        prev = t
        ref = track.at(t) if track is not None else None
        if track is not None and ref is None:
            dropped["before" if table is None else "after"] += 1
        else:
            if table is None:  # the first sample says whether the velocities are logged
                table = Table(f, qd=len(msg.velocity) > max(idx), qref=track is not None)
            values = _sample(msg, idx, settings.joints, table.has_qd, where)
            table.add(t, k, values + (ref or []))
        if tick is not None:
            tick(1)
    if table is None or table.n < MIN_SAMPLES:
        n = 0 if table is None else table.n
        extra = f" ({dropped['before']} before the first reference point)" if dropped["before"] else ""
        raise BagImportError(f"{bag}: topic {topic}: {n} samples{extra}; at least {MIN_SAMPLES} are needed")
    dropped["decoded"] = decode.label
    return table, dropped


def _rate(table: Table, bag: str, topic: str) -> tuple[float | None, list[str], str]:
    """The sample rate the reader will accept for these stamps, once it has put stamps that
    jitter on their uniform grid and split the file at gaps (estimation/log_timing.py), rounded
    to 9 digits; the notes on jitter and gaps; or None and where the stamps are furthest off."""
    t = (np.frombuffer(table.stamps, dtype=np.int64) - table.first) / NS
    grid, jitter = log_timing.restamped(t)
    gaps = log_timing.gaps(grid)
    dt = np.diff(grid)
    steps = np.delete(dt, gaps)
    rate = float(f"{1.0 / float(np.median(steps)):.9g}")
    notes = [f"the header stamps jitter by up to {1e3 * jitter:.3g} ms around a uniform grid: the reader puts them "
             "on it"] if jitter else []
    if gaps.size:
        notes.append(f"{gaps.size} gap(s) in the stamps (the first before message {table.first_message + gaps[0] + 1}):"
                     " the reader splits the file there into segments")
    k, off = log_timing.worst_step(grid, rate)
    if off <= 0.999 * log_timing.RATE_TOLERANCE:
        return rate, notes, ""
    return None, notes, (f"{bag}: topic {topic}: the header stamps are not uniform: a step of {dt[k]:.6g} s before "
                         f"message {table.first_message + k + 1}, against {1 / rate:.6g} s (the contract allows 0.1 % "
                         f"once jitter within {log_timing.JITTER_STEPS:g} of a step is put on a grid)")


def _sidecar(table: Table, dropped: dict, settings: ImportSettings, track: ReferenceTrack | None,
             bag: str) -> tuple[dict, list[str], float | None]:
    """The sidecar of the imported file, the notes the summary repeats, and the sample rate.
    Refuses a drive on stamps that are not uniform (its replay needs the rate)."""
    rate, timing, uneven = _rate(table, bag, settings.joint_topic)
    drive = settings.drive
    if uneven and drive is not None:
        raise BagImportError(f"{uneven}: a pd controller needs a uniform sample rate (import without --kp/--kd, "
                             "or resample the log)")
    if drive is not None and drive.velocity_cutoff_hz is not None \
            and not drive.velocity_cutoff_hz < 0.5 * float(drive.rate_hz or rate or 0.0):
        raise BagImportError(f"drive: the velocity cut-off {drive.velocity_cutoff_hz:g} Hz is not below half the "
                             f"drive's rate ({drive.rate_hz or rate:g} Hz)")
    notes = [settings.joints.describe(), *timing]
    if dropped["decoded"] != BAGS_OWN:
        notes.append(f"joint states decoded with {dropped['decoded']} (the bag carries none)")
    notes.append(track.describe() if track is not None else "no reference (no reference topic named)")
    for side, what in (("before", "before the first reference point"), ("after", "after the last reference point")):
        if dropped[side]:
            notes.append(f"{dropped[side]} joint states {what} dropped")
    meta: dict = {}
    if rate is not None:
        meta["sample_rate_hz"] = rate
    else:
        notes.append(uneven + "; no sample_rate_hz written")
    if settings.encoder_counts:
        counts = settings.encoder_counts * settings.joints.gear_ratio
        meta["encoder_counts_per_rev"] = max(1, round(counts))
        if settings.joints.gear_ratio != 1.0:
            notes.append(f"encoder {settings.encoder_counts} counts per revolution on the motor side: "
                         f"{meta['encoder_counts_per_rev']} per arm revolution")
    if drive is not None:
        meta["controller"] = drive.sidecar()
    else:
        notes.append("no controller (no drive gains given): output error refuses this file (its closed-loop "
                     "replay needs the drive), validate predicts it by inverse dynamics")
    return meta, notes, rate


def import_bag(bag, csv_path, settings: ImportSettings, progress=None) -> ImportResult:
    """Convert one ROS 2 bag to ``csv_path`` and its sidecar (``.json`` beside it); the CSV is
    streamed to a temporary file that replaces ``csv_path`` only when the import succeeds.
    ``progress(fraction)`` is called as messages are read."""
    csv_path = Path(csv_path).with_suffix(".csv")
    name = str(bag)
    with open_bag(bag) as reader:
        joint_conns = topic_connections(reader, settings.joint_topic, (JOINT_STATE,), name, "joint states")
        ref_conns = [] if not settings.qref_topic else \
            topic_connections(reader, settings.qref_topic, REFERENCE_TYPES, name, "controller reference")
        tick = _ticker(progress, sum(c.msgcount for c in joint_conns + ref_conns))
        track = None if not settings.qref_topic else \
            read_reference(reader, settings.qref_topic, settings.joints, name, tick)
        storage = "mcap" if any(Path(str(p)).suffix == ".mcap" or list(Path(str(p)).glob("*.mcap"))
                                for p in reader.paths) else "sqlite3"
        with atomic_stream(csv_path) as f:
            table, dropped = stream_joint_states(reader, settings, name, f, track, tick)
            meta, notes, rate = _sidecar(table, dropped, settings, track, name)
    peak = peak_memory_mib()
    first = seconds_text(table.first)
    head = (f"imported by deltabench import from the ROS 2 bag {name} ({storage} storage): {table.n} "
            f"{JOINT_STATE} messages of topic {settings.joint_topic}; t is their header stamp relative to the "
            f"first sample's, {first} s")
    tail = [] if peak is None else [f"peak memory of the importing process {peak:.0f} MiB (ru_maxrss)"]
    meta["notes"] = "; ".join([head, *notes, *tail])
    sidecar = atomic_write_json(csv_path.with_suffix(".json"), meta, "measurement")
    return ImportResult(csv=csv_path, sidecar=sidecar, meta=meta, samples=table.n, first_stamp=first,
                        duration_s=(table.last - table.first) / NS, rate_hz=rate, columns=table.columns,
                        reference=None if track is None else track.describe(), peak_memory_mib=peak, notes=notes)
