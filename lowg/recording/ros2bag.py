"""A recording written as a ROS 2 rig would log it: a rosbag2 folder of standard messages,
through rosbags (its CDR serializer, its rosbag2 writer with MCAP storage).

This is the worked example of docs/recordings.md: the topics, types and units below are
the ones its ``[recording]`` mapping reads. It turns lowg's own recordings into bags, so
that the ROS 2 path is tested and benchmarked on data whose truth is known.

| topic | type | holds |
| --- | --- | --- |
| /load_cell/wrench | geometry_msgs/msg/WrenchStamped | wrench.force.z: tension, N |
| /drive/voltage | std_msgs/msg/Float64 | data: armature voltage, V |
| /drive/current | std_msgs/msg/Float64 | data: armature current, mA |
| /drive/command | std_msgs/msg/Float64 | data: the voltage the controller computed, V |
| /joint_states | sensor_msgs/msg/JointState | drum and rod: position (rad), velocity (rad/s) |
| /load/imu | sensor_msgs/msg/Imu | linear_acceleration.z: load acceleration, m/s^2 |
| /stage/state | sensor_msgs/msg/JointState | stage: position (m), velocity (m/s) |
| /tension_setpoint | std_msgs/msg/Float64 | data: tension reference, N (on change) |
| /rig/info | std_msgs/msg/String | data: JSON with rig_id, load_mass_kg, experiment |

Stamps (``header.stamp``) equal the log times.
"""

import json
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import yaml
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from .result import RawRead

__all__ = ["write_bag"]

_STORE = get_typestore(Stores.ROS2_HUMBLE)
_T = _STORE.types


def _stamp(t_ns: int):
    return _T["builtin_interfaces/msg/Time"](sec=int(t_ns // 10**9), nanosec=int(t_ns % 10**9))


def _header(t_ns: int, frame: str):
    return _T["std_msgs/msg/Header"](stamp=_stamp(t_ns), frame_id=frame)


def _messages(raw: RawRead, info: Mapping[str, object]) -> dict[str, tuple[str, list]]:
    """{topic: (type, [(log time, message)])} of a lowg recording's topics."""
    t = {k: v.log_time_ns for k, v in raw.topics.items()}
    v = {k: d.values for k, d in raw.topics.items()}
    vec, f64 = _T["geometry_msgs/msg/Vector3"], _T["std_msgs/msg/Float64"]
    quat = _T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    joint, cov = _T["sensor_msgs/msg/JointState"], np.zeros(9)
    zero = vec(x=0.0, y=0.0, z=0.0)
    tension, motor, rod, load = (v["/rig/tension"], v["/rig/motor"], v["/rig/buffer"],
                                 v["/rig/load"])
    out = {
        "/load_cell/wrench": ("geometry_msgs/msg/WrenchStamped", [
            (ts, _T["geometry_msgs/msg/WrenchStamped"](
                header=_header(ts, "load_cell"),
                wrench=_T["geometry_msgs/msg/Wrench"](force=vec(x=0.0, y=0.0, z=fz),
                                                      torque=zero)))
            for ts, fz in zip(t["/rig/tension"].tolist(), tension["force_n"].tolist(),
                              strict=True)]),
        "/drive/voltage": ("std_msgs/msg/Float64", [
            (ts, f64(data=x)) for ts, x in zip(t["/rig/motor"].tolist(),
                                               motor["voltage_v"].tolist(), strict=True)]),
        "/drive/current": ("std_msgs/msg/Float64", [
            (ts, f64(data=x * 1e3)) for ts, x in zip(t["/rig/motor"].tolist(),
                                                     motor["current_a"].tolist(), strict=True)]),
        "/joint_states": ("sensor_msgs/msg/JointState", [
            (ts, joint(header=_header(ts, "base"), name=["drum", "rod"],
                       position=np.array([a, r]), velocity=np.array([w, 0.0]),
                       effort=np.zeros(0)))
            for ts, a, w, r in zip(t["/rig/motor"].tolist(), motor["angle_rad"].tolist(),
                                   motor["velocity_rad_s"].tolist(), rod["angle_rad"].tolist(),
                                   strict=True)]),
        "/load/imu": ("sensor_msgs/msg/Imu", [
            (ts, _T["sensor_msgs/msg/Imu"](
                header=_header(ts, "load"), orientation=quat, orientation_covariance=cov,
                angular_velocity=zero, angular_velocity_covariance=cov,
                linear_acceleration=vec(x=0.0, y=0.0, z=a), linear_acceleration_covariance=cov))
            for ts, a in zip(t["/rig/load"].tolist(), load["accel_m_s2"].tolist(),
                             strict=True)]),
        "/tension_setpoint": ("std_msgs/msg/Float64", [
            (ts, f64(data=x)) for ts, x in zip(t["/rig/setpoint"].tolist(),
                                               v["/rig/setpoint"]["tension_n"].tolist(),
                                               strict=True)]),
        "/rig/info": ("std_msgs/msg/String", [
            (int(t["/rig/setpoint"][0]), _T["std_msgs/msg/String"](data=json.dumps(info)))]),
    }
    if "/rig/controller" in v:
        out["/drive/command"] = ("std_msgs/msg/Float64", [
            (ts, f64(data=x)) for ts, x in zip(t["/rig/controller"].tolist(),
                                               v["/rig/controller"]["u_v"].tolist(),
                                               strict=True)])
    if "position_m" in load and not np.isnan(load["position_m"]).all():
        out["/stage/state"] = ("sensor_msgs/msg/JointState", [
            (ts, joint(header=_header(ts, "stage"), name=["stage"], position=np.array([p]),
                       velocity=np.array([w]), effort=np.zeros(0)))
            for ts, p, w in zip(t["/rig/load"].tolist(), load["position_m"].tolist(),
                                load["velocity_m_s"].tolist(), strict=True)])
    return out


def _write_part(folder: Path, messages: dict[str, tuple[str, list]], lo: int, hi: int) -> None:
    writer = Writer(folder, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conns = {topic: writer.add_connection(topic, typ, typestore=_STORE)
             for topic, (typ, _) in messages.items()}
    events = sorted((ts, topic, k) for topic, (_, msgs) in messages.items()
                    for k, (ts, _) in enumerate(msgs) if lo <= ts < hi)
    for ts, topic, k in events:
        typ, msgs = messages[topic]
        writer.write(conns[topic], ts, _STORE.serialize_cdr(msgs[k][1], typ))
    writer.close()


def write_bag(raw: RawRead, rig: Mapping[str, object], out: Path, *, parts: int = 1) -> Path:
    """Write the lowg recording ``raw`` (read_topics of every spec topic) as the rosbag2
    folder ``out``, split into ``parts`` .mcap files of equal time spans; ``rig`` (rig_id,
    load_mass_kg, experiment) goes into the /rig/info message."""
    messages = _messages(raw, rig)
    times = np.concatenate([[ts for ts, _ in m] for _, m in messages.values()])
    edges = np.linspace(times.min(), times.max() + 1, parts + 1).round().astype(np.int64)
    out = Path(out)
    if parts == 1:
        _write_part(out, messages, int(edges[0]), int(edges[1]))
        return out
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        infos = []
        for k in range(parts):
            folder = Path(tmp) / f"{out.name}_{k}"
            _write_part(folder, messages, int(edges[k]), int(edges[k + 1]))
            infos.append(yaml.safe_load((folder / "metadata.yaml").read_text())
                         ["rosbag2_bagfile_information"])
        out.mkdir()
        for k in range(parts):
            shutil.move(Path(tmp) / f"{out.name}_{k}" / f"{out.name}_{k}.mcap", out)
        merged = dict(infos[0])
        merged["relative_file_paths"] = [f"{out.name}_{k}.mcap" for k in range(parts)]
        merged["files"] = [f for i in infos for f in i["files"]]
        merged["message_count"] = sum(i["message_count"] for i in infos)
        start = min(i["starting_time"]["nanoseconds_since_epoch"] for i in infos)
        end = max(i["starting_time"]["nanoseconds_since_epoch"] + i["duration"]["nanoseconds"]
                  for i in infos)
        merged["starting_time"] = {"nanoseconds_since_epoch": start}
        merged["duration"] = {"nanoseconds": end - start}
        counts: dict[str, dict] = {}
        for i in infos:
            for entry in i["topics_with_message_count"]:
                name = entry["topic_metadata"]["name"]
                counts.setdefault(name, {**entry, "message_count": 0})
                counts[name]["message_count"] += entry["message_count"]
        merged["topics_with_message_count"] = list(counts.values())
        (out / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information":
                                                           merged}))
    return out
