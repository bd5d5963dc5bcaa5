"""The controller's reference of a ROS 2 bag import, as a track of time-stamped angles.

Two message types give it:

- ``trajectory_msgs/msg/JointTrajectory``: the commanded trajectories. A point's time is the
  message's header stamp plus its ``time_from_start`` (a zero stamp means "start on receipt",
  and the bag's receive time is then taken, as the trajectory controller does). From its
  start a new trajectory replaces what was left of the previous one, going from where the
  reference was then to its first point; after the last point the reference holds it, as
  the controller does.
- ``control_msgs/msg/JointTrajectoryControllerState``: the controller's own state, one point
  per message at its header stamp, from ``reference`` (or ``desired``, its name before
  control_msgs 4.4). rosbags' type stores do not include control_msgs, and a bag recorded
  with ROS 2 Humble's sqlite3 storage carries no definitions, so the known layouts of the
  message are tried in turn (``CONTROLLER_STATE_LAYOUTS``).

The track is read in one pass over the reference topic before the joint states are streamed;
it keeps 32 bytes a point (a stamp and three angles, mapped to the arm side by the
``JointMap``), not the messages. ``ReferenceTrack.at`` interpolates it linearly at the
joint-state stamps, which arrive in increasing order.
"""

from __future__ import annotations

from array import array
from bisect import bisect_left, bisect_right
from dataclasses import dataclass, field

from .rosbag_joints import BAGS_OWN, BagImportError, Decoder, JointMap, stamp_ns

TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
CONTROLLER_STATE = "control_msgs/msg/JointTrajectoryControllerState"
REFERENCE_TYPES = (TRAJECTORY, CONTROLLER_STATE)

_POINT = "trajectory_msgs/JointTrajectoryPoint"
_MULTI = "trajectory_msgs/MultiDOFJointTrajectoryPoint"


def _layout(points: list[str], multi: list[str], tail: str = "") -> str:
    return "\n".join(["std_msgs/Header header", "string[] joint_names", *(f"{_POINT} {p}" for p in points),
                      "string[] multi_dof_joint_names", *(f"{_MULTI} multi_dof_{p}" for p in multi), tail]) + "\n"


# The field lists of control_msgs' JointTrajectoryControllerState.msg over its releases (the
# definitions are the package's interface, not code): tried in this order when the bag has none.
CONTROLLER_STATE_LAYOUTS = {
    "the control_msgs >= 4.4 layout (Humble)": _layout(
        "reference feedback error output desired actual".split(),
        "reference feedback error output desired actual".split()),
    "the control_msgs < 4.4 layout (Foxy to early Humble)": _layout(
        "desired actual error".split(), "desired actual error".split()),
    "the control_msgs >= 5.3 layout (Jazzy)": _layout(
        "reference feedback error output".split(), "reference feedback error output".split(),
        "float64 speed_scaling_factor"),
    "the control_msgs 5.0 layout (Iron)": _layout(
        "reference feedback error output".split(), "reference feedback error output".split()),
}


@dataclass
class ReferenceTrack:
    """Stamped reference angles (arm side, rad), strictly increasing in time."""

    topic: str
    msgtype: str
    hold: bool  # after the last point: held (a trajectory's end) or unknown (a sampled state)
    times: array = field(default_factory=lambda: array("q"))
    angles: array = field(default_factory=lambda: array("d"))  # 3 a point
    messages: int = 0
    notes: list[str] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)  # what was skipped, replaced, taken on receipt
    cursor: int = 0

    def __len__(self) -> int:
        return len(self.times)

    def append(self, t: int, values) -> None:
        self.times.append(t)
        self.angles.extend(values)

    def replace_from(self, t: int) -> int:
        """Drop the points at or after ``t`` (a new trajectory takes over there); how many."""
        k = bisect_left(self.times, t)
        dropped = len(self.times) - k
        del self.times[k:]
        del self.angles[3 * k:]
        return dropped

    def at(self, t: int) -> list[float] | None:
        """The reference at stamp ``t`` (ns): linear between the points around it, exactly a
        point's angles at its stamp; None before the first point, and after the last one of
        a sampled state. Stamps must come in increasing order (a cursor follows them)."""
        times, n = self.times, len(self.times)
        if not n or t < times[0]:
            return None
        k = self.cursor
        while k + 1 < n and times[k + 1] <= t:
            k += 1
        self.cursor = k
        return self.between(k, t)

    def value_at(self, t: int) -> list[float] | None:
        """``at`` for any stamp, in any order (a search, not the cursor)."""
        if not len(self.times) or t < self.times[0]:
            return None
        return self.between(bisect_right(self.times, t) - 1, t)

    def between(self, k: int, t: int) -> list[float] | None:
        """The reference at ``t`` from point ``k`` (the last at or before ``t``) and the next."""
        times, a = self.times, self.angles
        if t == times[k] or k + 1 == len(times):
            if t > times[k] and not self.hold:
                return None
            return [a[3 * k], a[3 * k + 1], a[3 * k + 2]]
        w = (t - times[k]) / (times[k + 1] - times[k])
        return [a[3 * k + i] + w * (a[3 * k + 3 + i] - a[3 * k + i]) for i in range(3)]

    def count(self, what: str, n: int = 1) -> None:
        self.counts[what] = self.counts.get(what, 0) + n

    def describe(self) -> str:
        what = "trajectories" if self.msgtype == TRAJECTORY else "controller states"
        text = (f"reference from topic {self.topic} ({self.msgtype}: {self.messages} {what}, {len(self)} points), "
                "linearly interpolated at the joint-state stamps")
        counted = [f"{COUNTED[k]}: {n}" for k, n in self.counts.items()]
        return "; ".join([text, *self.notes, *counted])


COUNTED = {"empty": "empty trajectories skipped",
           "replaced": "points of a trajectory replaced by the next one",
           "on_receipt": "trajectories with a zero header stamp, started at their bag receive time"}


def _mapped(joints: JointMap, positions, idx, where: str) -> list[float]:
    if len(positions) <= max(idx):
        raise BagImportError(f"{where}: {len(positions)} positions for the joints named")
    return [joints.angle_scale[i] * float(positions[idx[i]]) + joints.offsets[i] for i in range(3)]


def add_trajectory(track: ReferenceTrack, msg, received: int, joints: JointMap, where: str) -> None:
    """A JointTrajectory message into the track, as the trajectory controller takes it: from
    its start (the header stamp) on it replaces what was left of the track, starting from
    where the reference was then (held, or on the way) towards its first point."""
    if not len(msg.points):
        track.count("empty")
        return
    idx = joints.indices(msg.joint_names, f"{where}, field joint_names")
    start = stamp_ns(msg.header.stamp, f"{where}, field header.stamp")
    if start == 0:  # "start on receipt", as the trajectory controller reads it
        start = received
        track.count("on_receipt")
    pts: list[tuple[int, list[float]]] = []
    for k, p in enumerate(msg.points):
        after = stamp_ns(p.time_from_start, f"{where}, field points[{k}].time_from_start")
        if after < 0 or (pts and start + after <= pts[-1][0]):
            raise BagImportError(f"{where}, field points[{k}].time_from_start: "
                                 + ("negative" if after < 0 else "not after the point before it"))
        pts.append((start + after, _mapped(joints, p.positions, idx, f"{where}, field points[{k}].positions")))
    then = track.value_at(start)
    dropped = track.replace_from(start)
    if dropped:
        track.count("replaced", dropped)
    if then is not None and pts[0][0] > start:
        track.append(start, then)
    for t, q in pts:
        track.append(t, q)


def add_state(track: ReferenceTrack, msg, joints: JointMap, where: str) -> None:
    """A JointTrajectoryControllerState message into the track: one point, at its stamp."""
    idx = joints.indices(msg.joint_names, f"{where}, field joint_names")
    point, used = None, ""
    # the setpoint: control_msgs >= 4.4 names it `reference`, earlier releases `desired`
    for label, read in (("field reference", lambda m: m.reference), ("field desired", lambda m: m.desired)):
        try:
            p = read(msg)
        except AttributeError:
            continue
        if p is not None and len(p.positions):
            point, used = p, label
            break
    if point is None:
        raise BagImportError(f"{where}: fields reference.positions and desired.positions are both empty")
    t = stamp_ns(msg.header.stamp, f"{where}, field header.stamp")
    if len(track) and t <= track.times[-1]:
        raise BagImportError(f"{where}, field header.stamp: not after the message before it")
    track.append(t, _mapped(joints, point.positions, idx, f"{where}, {used}.positions"))
    if track.messages == 0:
        track.notes.append(f"positions of {used}")


def read_reference(reader, topic: str, joints: JointMap, bag: str, tick=None) -> ReferenceTrack:
    """The reference track of ``topic`` (read message by message); ``tick(n)`` after each."""
    conns = [c for c in reader.connections if c.topic == topic]
    msgtype = conns[0].msgtype
    layouts = CONTROLLER_STATE_LAYOUTS if msgtype == CONTROLLER_STATE else None
    decode = Decoder(reader, msgtype, layouts)
    track = ReferenceTrack(topic, msgtype, hold=msgtype == TRAJECTORY)
    for k, (_, received, raw) in enumerate(reader.messages(connections=conns)):
        where = f"{bag}: topic {topic}, message {k}"
        msg = decode(raw, where)
        if msgtype == TRAJECTORY:
            add_trajectory(track, msg, received, joints, where)
        else:
            add_state(track, msg, joints, where)
        track.messages += 1
        if tick is not None:
            tick(1)
    if decode.label and decode.label != BAGS_OWN:
        track.notes.insert(0, f"decoded with {decode.label}")
    if not len(track):
        raise BagImportError(f"{bag}: topic {topic}: no reference point in its {track.messages} message(s)")
    return track
