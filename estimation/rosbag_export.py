"""An excitation as a ROS 2 bag: one trajectory_msgs/msg/JointTrajectory a joint trajectory
controller (ros2_control's joint_trajectory_controller) runs as it comes, written through
rosbags (no ROS installation)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
TOPIC = "/joint_trajectory_controller/joint_trajectory"


def write_trajectory_bag(path, t, q, qd, qdd, joints, topic: str = TOPIC, start_ns: int = 0,
                         storage: str = "sqlite3") -> Path:
    """``t`` (s, from 0), angles, velocities and accelerations (rad, rad/s, rad/s^2; one column
    per joint of ``joints``) as one JointTrajectory message, every sample a point at its
    time_from_start, stamped (header and bag) ``start_ns``: 0 means "start on receipt"."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    ns = np.rint(np.asarray(t, float) * 1e9).astype(np.int64)
    duration = T["builtin_interfaces/msg/Duration"]
    empty = np.array([], float)
    points = [T["trajectory_msgs/msg/JointTrajectoryPoint"](
        positions=np.asarray(q[k], float), velocities=np.asarray(qd[k], float),
        accelerations=np.asarray(qdd[k], float), effort=empty,
        time_from_start=duration(sec=int(ns[k] // 10**9), nanosec=int(ns[k] % 10**9))) for k in range(len(ns))]
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
        sec=int(start_ns // 10**9), nanosec=int(start_ns % 10**9)), frame_id="")
    msg = T[TRAJECTORY](header=header, joint_names=list(joints), points=points)
    path = Path(path)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conn = w.add_connection(topic, TRAJECTORY, typestore=ts)
        w.write(conn, int(start_ns), ts.serialize_cdr(msg, TRAJECTORY))
    return path
