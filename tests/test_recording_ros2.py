"""ROS 2 recordings: the bulk CDR decoder against the official decoders, rosbag2 folders
(split, broken), the mapping of docs/recordings.md's worked example, rig facts from a
message, inferred experiments, protobuf; and a simulated day as bags identifies as the
same day's lowg-rig-log/1 files do."""

import dataclasses
import json
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.records import Schema
from mcap.writer import Writer as McapWriter
from rosbags.typesys import Stores, get_typestore

from lowg.core.fields import build
from lowg.identify import identify
from lowg.pipeline.config import DEFAULT_RIG_CONFIG
from lowg.recording import (
    TOPICS,
    RecordingConfig,
    RecordingError,
    TopicWant,
    read_recording,
    read_topics,
    read_topics_generic,
)
from lowg.recording.cdr import CdrDecoder
from lowg.recording.ros2bag import write_bag
from lowg.rig.experiments import simulate_experiment

REPO = Path(__file__).resolve().parents[1]
STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types
T0_NS = 1_767_225_600 * 10**9


def docs_mapping_text() -> str:
    """The [recording] table of docs/recordings.md's worked example."""
    text = (REPO / "docs" / "recordings.md").read_text()
    return re.search(r"<!-- ros2-mapping.*?-->\n```toml\n(.*?)```", text, re.S)[1]


def ros2_config(cfg, **changes) -> RecordingConfig:
    table = {**tomllib.loads(docs_mapping_text())["recording"], "infer": cfg.recording.infer}
    rec = build(RecordingConfig, table, "recording").for_rig(
        cfg.rig.gravity_m_s2, cfg.rig.mass_min_kg, cfg.rig.mass_max_kg)
    return dataclasses.replace(rec, **changes)


def ros2_config_file(tmp_path: Path) -> Path:
    """data/rig.toml with the worked example's [recording] table in place of ours (its
    [recording.infer] kept)."""
    text = DEFAULT_RIG_CONFIG.read_text()
    start, end = text.index("[recording]"), text.index("[recording.infer]")
    path = tmp_path / "ros2_rig.toml"
    path.write_text(text[:start] + docs_mapping_text() + "\n" + text[end:])
    return path


def lowg(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "lowg", *map(str, args)],
                          capture_output=True, text=True, check=False, cwd=REPO)


def assert_one_line(run, *names):
    assert run.returncode == 2, (run.returncode, run.stdout, run.stderr)
    assert "Traceback" not in run.stderr
    assert run.stderr.count("\n") == 1, run.stderr
    assert run.stderr.startswith("lowg: error: ")
    for name in names:
        assert name in run.stderr, (name, run.stderr)


def as_bag(cfg, src: Path, out: Path, *, parts: int = 1, info=None) -> Path:
    """The lowg recording ``src`` as the worked example's bag."""
    raw = read_topics(src, dict(TOPICS))
    rig = raw.metadata["rig"]
    info = {"rig_id": rig["rig_id"], "load_mass_kg": float(rig["load_mass_kg"]),
            "experiment": rig["experiment"]} if info is None else info
    return write_bag(raw, info, out, parts=parts)


# ---------------------------------------------------------------------------------------
# The bulk decoder against the official one, message for message


def _stamp(k):
    return T["builtin_interfaces/msg/Time"](sec=1_767_225_600 + k // 1000,
                                            nanosec=(k % 1000) * 1_000_000 + 7)


def _header(k, rng):
    frame = "f" * int(rng.integers(0, 12))  # frame ids of varying length move the rest
    return T["std_msgs/msg/Header"](stamp=_stamp(k), frame_id=frame)


def _vec(rng):
    return T["geometry_msgs/msg/Vector3"](**dict(zip("xyz", rng.normal(size=3), strict=True)))


def _messages(typename: str, n: int, rng) -> list:
    out = []
    for k in range(n):
        if typename == "std_msgs/msg/Float64":
            out.append(T[typename](data=float(rng.normal())))
        elif typename == "geometry_msgs/msg/WrenchStamped":
            out.append(T[typename](header=_header(k, rng), wrench=T["geometry_msgs/msg/Wrench"](
                force=_vec(rng), torque=_vec(rng))))
        elif typename == "sensor_msgs/msg/JointState":
            m = int(rng.integers(1, 4))  # 1 to 3 joints: position[2] is sometimes absent
            out.append(T[typename](header=_header(k, rng),
                                   name=[f"j{'x' * int(rng.integers(0, 5))}{i}" for i in range(m)],
                                   position=rng.normal(size=m), velocity=rng.normal(size=m),
                                   effort=rng.normal(size=int(rng.integers(0, 3)))))
        else:
            q = rng.normal(size=4)
            out.append(T[typename](
                header=_header(k, rng), orientation=T["geometry_msgs/msg/Quaternion"](
                    **dict(zip("xyzw", q / np.linalg.norm(q), strict=True))),
                orientation_covariance=rng.normal(size=9), angular_velocity=_vec(rng),
                angular_velocity_covariance=rng.normal(size=9), linear_acceleration=_vec(rng),
                linear_acceleration_covariance=rng.normal(size=9)))
    return out


HOT = {  # type: (required fields, optional fields)
    "std_msgs/msg/Float64": (("data",), ()),
    "geometry_msgs/msg/WrenchStamped": (("wrench.force.x", "wrench.force.z",
                                         "wrench.torque.y"), ()),
    "sensor_msgs/msg/JointState": (("position[0]", "velocity[0]"),
                                   ("position[2]", "velocity[1]", "effort[0]")),
    "sensor_msgs/msg/Imu": (("linear_acceleration.z", "orientation.w",
                             "angular_velocity.x"), ("orientation_covariance[4]",)),
}


def test_bulk_cdr_decoding_equals_the_mcap_ros2_decoder(tmp_path):
    # The four hot types, 3000 messages each with seeded values, frame ids and joint
    # counts (rosbags' CDR serializer, the mcap Writer, 64 KiB chunks): our bulk path
    # (checked to be the one used) gives exactly what the official decoder gives, NaN
    # where an optional element is absent; stamps as the sample time.
    rng = np.random.default_rng(13)
    path = tmp_path / "hot.mcap"
    wants = {}
    with path.open("wb") as fh:
        w = McapWriter(fh, chunk_size=64 * 1024)
        w.start(profile="ros2", library="lowg-tests")
        for typename, (req, opt) in HOT.items():
            msgdef, _ = STORE.generate_msgdef(typename, ros_version=2)
            sid = w.register_schema(typename, "ros2msg", msgdef.encode())
            topic = "/" + typename.split("/")[-1].lower()
            cid = w.register_channel(topic, "cdr", sid)
            time = "log_time" if typename.startswith("std_msgs") else "header.stamp"
            wants[topic] = TopicWant(req, opt, time)
            for k, msg in enumerate(_messages(typename, 3000, rng)):
                t = T0_NS + k * 1_000_000
                w.add_message(cid, log_time=t, publish_time=t,
                              data=bytes(STORE.serialize_cdr(msg, typename)))
            schema = Schema(id=sid, name=typename, encoding="ros2msg", data=msgdef.encode())
            assert CdrDecoder(path, topic, schema, wants[topic], None).program is not None
        w.finish()
    ours = read_topics(path, wants)
    official = read_topics_generic(path, wants)
    assert set(official) == set(wants)
    for topic, data in official.items():
        np.testing.assert_array_equal(ours.topics[topic].log_time_ns, data.log_time_ns)
        for name, values in data.values.items():
            np.testing.assert_array_equal(ours.topics[topic].values[name], values,
                                          err_msg=f"{topic} {name}")
    joints = ours.topics["/jointstate"].values["position[2]"]
    assert 0 < np.isnan(joints).sum() < len(joints)
    wrench = ours.topics["/wrenchstamped"].log_time_ns
    assert wrench[1] - wrench[0] == 1_000_000
    assert wrench[0] % 1000 == 7


IDL = """================================================================================
IDL: geometry_msgs/msg/WrenchStamped
module geometry_msgs { module msg {
  struct WrenchStamped { std_msgs::msg::Header header; geometry_msgs::msg::Wrench wrench; };
}; };
================================================================================
IDL: std_msgs/msg/Header
module std_msgs { module msg {
  struct Header { builtin_interfaces::msg::Time stamp; string frame_id; };
}; };
================================================================================
IDL: builtin_interfaces/msg/Time
module builtin_interfaces { module msg { struct Time { int32 sec; uint32 nanosec; }; }; };
================================================================================
IDL: geometry_msgs/msg/Wrench
module geometry_msgs { module msg {
  struct Wrench { geometry_msgs::msg::Vector3 force; geometry_msgs::msg::Vector3 torque; };
}; };
================================================================================
IDL: geometry_msgs/msg/Vector3
module geometry_msgs { module msg { struct Vector3 { double x; double y; double z; }; }; };
"""


def test_ros2idl_schemas_decode_in_bulk_as_rosbags_does(tmp_path):
    # A WrenchStamped channel whose schema is ROS 2 IDL (which the mcap ROS 2 decoder does
    # not read): our bulk path equals rosbags' deserializer message for message.
    rng = np.random.default_rng(14)
    path = tmp_path / "idl.mcap"
    with path.open("wb") as fh:
        w = McapWriter(fh, chunk_size=32 * 1024)
        w.start(profile="ros2", library="lowg-tests")
        sid = w.register_schema("geometry_msgs/msg/WrenchStamped", "ros2idl", IDL.encode())
        cid = w.register_channel("/wrench", "cdr", sid)
        for k, msg in enumerate(_messages("geometry_msgs/msg/WrenchStamped", 2000, rng)):
            w.add_message(cid, log_time=T0_NS + k * 1_000_000, publish_time=T0_NS,
                          data=bytes(STORE.serialize_cdr(msg, "geometry_msgs/msg/WrenchStamped")))
        w.finish()
    want = {"/wrench": TopicWant(("wrench.force.z", "wrench.torque.x"), (), "header.stamp")}
    ours, official = read_topics(path, want), read_topics_generic(path, want)
    for name, values in official["/wrench"].values.items():
        np.testing.assert_array_equal(ours.topics["/wrench"].values[name], values)
    np.testing.assert_array_equal(ours.topics["/wrench"].log_time_ns,
                                  official["/wrench"].log_time_ns)


# ---------------------------------------------------------------------------------------
# A simulated day as bags


DAY = {"friction_sweep": 60.0, "buffer_excitation": 30.0, "disturbance": 10.0}


@pytest.fixture(scope="module")
def ros2_day(cfg, tmp_path_factory):
    """The identification tests' default day at 50 kg, as lowg-rig-log/1 files and as the
    worked example's bags (the sweep split in three parts)."""
    tmp = tmp_path_factory.mktemp("ros2day")
    files, bags = [], []
    for k, (experiment, duration) in enumerate(DAY.items()):
        src = simulate_experiment(cfg.experiments(), experiment, 50.0,
                                  tmp / f"{experiment}.mcap", duration_s=duration, seed=k)
        files.append(src)
        bags.append(as_bag(cfg, src, tmp / f"{experiment}_bag",
                           parts=3 if experiment == "friction_sweep" else 1))
    return files, bags


@pytest.mark.slow  # a day of bags written and identified both ways
def test_a_day_of_ros2_bags_identifies_as_its_json_recordings(cfg, ros2_day):
    # Must show (issue 13): the same values within 1e-9, and within the identify stage's
    # tolerances of the truth (tests/test_identify.py).
    from test_identify import TOLERANCES

    files, bags = ros2_day
    mapping = ros2_config(cfg)
    json_recs = [read_recording(f, cfg.recording) for f in files]
    bag_recs = [read_recording(b, mapping) for b in bags]
    assert len(bag_recs[0].parts) == 3
    for j, b in zip(json_recs, bag_recs, strict=True):
        assert b.experiment == j.experiment
        assert b.load_mass_kg == 50.0
        assert b.sources["load_mass_kg"] == "rig_info /rig/info"
    args = (cfg.rig, cfg.identify)
    ref, _ = identify(json_recs, *args)
    got, _ = identify(bag_recs, *args)
    truth = {k: v for r in json_recs for k, v in r.truth.items()}
    for key, est in ref.parameters.items():
        other = got.parameters[key]
        assert other.identified == est.identified, key
        if est.value is not None:
            assert other.value == pytest.approx(est.value, rel=1e-9, abs=1e-15), key
    for key, rel in TOLERANCES.items():
        assert got.parameters[key].value == pytest.approx(truth[key], rel=rel), key


@pytest.mark.slow  # a day of bags identified end to end: 20 s
def test_lowg_inspect_and_identify_read_bags(cfg, ros2_day, tmp_path):
    # Through the command line with the worked example's config: a split bag inspects as
    # valid (parts, sources, topics), and identify takes bag folders.
    _, bags = ros2_day
    config = ros2_config_file(tmp_path)
    run = lowg("inspect", "--config", config, "--json", bags[0])
    assert run.returncode == 0, run.stderr
    doc = json.loads(run.stdout)
    assert doc["format"] == "rosbag2"
    assert len(doc["parts"]) == 3
    assert doc["rig"]["experiment"] == "friction_sweep"
    assert doc["sources"]["controller"] == "[recording.defaults]"
    assert doc["topics"]["/joint_states"]["messages"] == 60_000
    run = lowg("identify", "--config", config, *bags[1:], "--out", tmp_path / "id")
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "id" / "identified.json").is_file()


def test_experiments_no_source_names_are_inferred_and_reported(cfg, ros2_day, tmp_path):
    # The bags read without their rig_info (rig id and mass from the defaults): the sweep,
    # the braked buffer excitation and the disturbance (inferred as operation), and a
    # hold at 10 kg, each inference reported.
    files, bags = ros2_day
    mapping = ros2_config(cfg, rig_info=None)
    defaults = dataclasses.replace(mapping.defaults, rig_id="r", load_mass_kg=50.0)
    expected = {"friction_sweep": "friction_sweep", "buffer_excitation": "buffer_excitation",
                "disturbance": "operation"}
    for src, bag in zip(files, bags, strict=True):
        rec = read_recording(bag, dataclasses.replace(mapping, defaults=defaults))
        assert rec.experiment == expected[src.stem], (src.stem, rec.sources["experiment"])
        assert rec.sources["experiment"].startswith("inferred from the content: ")
    hold = simulate_experiment(cfg.experiments(), "hold", 10.0, tmp_path / "hold.mcap",
                               duration_s=3.0, seed=9)
    light = dataclasses.replace(defaults, load_mass_kg=10.0)
    rec = read_recording(as_bag(cfg, hold, tmp_path / "hold"),
                         dataclasses.replace(mapping, defaults=light))
    assert rec.experiment == "hold"
    assert "drum still" in rec.sources["experiment"]


def test_rig_facts_come_from_the_defaults_when_no_message_has_them(cfg, ros2_day, tmp_path):
    # No /rig/info: [recording.defaults] gives rig id and mass; without them, one line.
    _, bags = ros2_day
    bag = tmp_path / "noinfo"
    shutil.copytree(bags[2], bag)
    mapping = dataclasses.replace(ros2_config(cfg), rig_info=None)
    with pytest.raises(RecordingError, match=r"no 'rig' metadata record, and no rig_id from "
                       r"\[recording.defaults\]"):
        read_recording(bag, mapping)
    defaults = dataclasses.replace(mapping.defaults, rig_id="rig-7", load_mass_kg=50.0)
    rec = read_recording(bag, dataclasses.replace(mapping, defaults=defaults))
    assert rec.rig["rig_id"] == "rig-7"
    assert rec.sources["load_mass_kg"] == "[recording.defaults]"
    wrong = dataclasses.replace(defaults, load_mass_kg=20.0)
    with pytest.raises(RecordingError, match=r"load_mass_kg 20 kg \(\[recording.defaults\]\) "
                       r"contradicts /tension_setpoint data 490 N at 9.8 m/s\^2 is 50 kg"):
        read_recording(bag, dataclasses.replace(mapping, defaults=wrong))


# ---------------------------------------------------------------------------------------
# Bad bags and mappings: one line each, exit 2


@pytest.fixture
def small_bag(cfg, tmp_path):
    src = simulate_experiment(cfg.experiments(), "hold", 30.0, tmp_path / "hold.mcap",
                              duration_s=1.0, seed=2)
    return as_bag(cfg, src, tmp_path / "bag", parts=2), ros2_config_file(tmp_path)


def test_a_bag_without_metadata_yaml(small_bag):
    bag, config = small_bag
    (bag / "metadata.yaml").unlink()
    assert_one_line(lowg("inspect", "--config", config, bag), f"{bag}: no metadata.yaml",
                    "2 .mcap files")


def test_a_split_bag_with_a_missing_part(small_bag):
    bag, config = small_bag
    (bag / "bag_1.mcap").unlink()
    assert_one_line(lowg("inspect", "--config", config, bag),
                    f"{bag}: part 2 of 2, bag_1.mcap, listed in metadata.yaml, is missing")


def test_a_bag_part_that_metadata_yaml_does_not_list(small_bag):
    bag, config = small_bag
    shutil.copy(bag / "bag_1.mcap", bag / "bag_2.mcap")
    assert_one_line(lowg("inspect", "--config", config, bag),
                    "holds bag_2.mcap, which metadata.yaml does not list")


def test_a_part_whose_message_count_differs_from_the_metadata(small_bag):
    bag, config = small_bag
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())
    meta["rosbag2_bagfile_information"]["files"][0]["message_count"] += 1
    (bag / "metadata.yaml").write_text(yaml.safe_dump(meta))
    assert_one_line(lowg("inspect", "--config", config, bag), "bag_0.mcap: holds",
                    "the bag's metadata.yaml says")


def test_a_schema_without_the_mapped_field(small_bag, tmp_path):
    bag, config = small_bag
    text = config.read_text().replace('field = "wrench.force.z"', 'field = "wrench.force.w"')
    config.write_text(text)
    assert_one_line(lowg("inspect", "--config", config, bag),
                    "/load_cell/wrench (geometry_msgs/msg/WrenchStamped) has no field "
                    "wrench.force.w (w is not in its schema)", "bag_0.mcap")


def test_a_topic_of_an_unexpected_type(small_bag):
    # /drive/voltage mapped as a Float64 but logged as a String (a logger that changed).
    bag, config = small_bag
    text = config.read_text().replace('{ name = "voltage_v", topic = "/drive/voltage"',
                                      '{ name = "voltage_v", topic = "/rig/info"')
    text = text.replace('rig_info = { topic = "/rig/info", field = "data" }\n', "")
    text = text.replace("[recording.defaults]\n", '[recording.defaults]\nrig_id = "r"\n'
                        "load_mass_kg = 30.0\n")
    config.write_text(text)
    assert_one_line(lowg("inspect", "--config", config, bag),
                    "/rig/info is of type std_msgs/msg/String, not std_msgs/msg/Float64 as "
                    "the mapping says")


def test_an_unknown_message_type(tmp_path, cfg):
    # CDR messages whose schema is a ROS 1 definition: named, not guessed at.
    path = tmp_path / "ros1.mcap"
    with path.open("wb") as fh:
        w = McapWriter(fh)
        w.start(profile="", library="lowg-tests")
        sid = w.register_schema("std_msgs/Float64", "ros1msg", b"float64 data")
        cid = w.register_channel("/drive/voltage", "cdr", sid)
        w.add_message(cid, log_time=T0_NS, publish_time=T0_NS, data=b"\0\1\0\0" + bytes(8))
        w.finish()
    with pytest.raises(RecordingError, match=r"/drive/voltage: unknown message type \(cdr "
                       r"messages with schema encoding 'ros1msg'\)"):
        read_recording(path, ros2_config(cfg))


# ---------------------------------------------------------------------------------------
# Protobuf, through the generic decoder


def test_protobuf_messages_read_through_the_mapping(tmp_path, cfg):
    # A rig logging protobuf (a Tension message with a nested Timestamp and a repeated
    # field): the mapping reads nested and indexed fields, the stamp, and a scale.
    from google.protobuf import descriptor_pb2, descriptor_pool, timestamp_pb2
    from google.protobuf.message_factory import GetMessageClass
    from mcap_protobuf.writer import Writer as ProtobufWriter

    fdp = descriptor_pb2.FileDescriptorProto(name="rig.proto", package="rig",
                                             dependency=["google/protobuf/timestamp.proto"])
    msg = fdp.message_type.add(name="Tension")
    f = descriptor_pb2.FieldDescriptorProto
    msg.field.add(name="stamp", number=1, type=f.TYPE_MESSAGE, label=f.LABEL_OPTIONAL,
                  type_name=".google.protobuf.Timestamp")
    msg.field.add(name="force_kn", number=2, type=f.TYPE_DOUBLE, label=f.LABEL_REPEATED)
    pool = descriptor_pool.DescriptorPool()
    pool.AddSerializedFile(timestamp_pb2.DESCRIPTOR.serialized_pb)
    pool.Add(fdp)
    tension = GetMessageClass(pool.FindMessageTypeByName("rig.Tension"))
    path = tmp_path / "proto.mcap"
    values = np.random.default_rng(3).normal(0.49, 0.01, 500)
    with path.open("wb") as fh:
        writer = ProtobufWriter(fh)
        for k, v in enumerate(values):
            t = T0_NS + k * 1_000_000
            m = tension(force_kn=[0.0, v])
            m.stamp.seconds, m.stamp.nanos = t // 10**9, t % 10**9
            writer.write_message("/cell", m, log_time=t + 5, publish_time=t)
        writer.finish()
    want = {"/cell": TopicWant(("force_kn[1]",), (), "stamp")}
    raw = read_topics(path, want)
    np.testing.assert_array_equal(raw.topics["/cell"].values["force_kn[1]"], values)
    np.testing.assert_array_equal(raw.topics["/cell"].log_time_ns,
                                  T0_NS + np.arange(500) * 1_000_000)
    generic = read_topics_generic(path, want)
    np.testing.assert_array_equal(generic["/cell"].values["force_kn[1]"], values)
    with pytest.raises(RecordingError, match=r"/cell has no field force_n in the message at "
                       rf"log time {T0_NS + 5} ns"):
        read_topics(path, {"/cell": TopicWant(("force_n",))})
