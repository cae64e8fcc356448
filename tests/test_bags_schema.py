"""Definitions and bulk CDR decoding, against rosbags' serializer; and no rclpy anywhere in the bag layer."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ddpg_ros.bags import msgdef
from ddpg_ros.bags.cdr import UnsupportedLayout, compile_layout, decode_bulk
from ddpg_ros.bags.msgdef import full_definition_text, parse_full_definition, resolve_definitions

REPO = Path(__file__).resolve().parents[1]


def test_embedded_definitions_when_no_ros_is_installed(tmp_path, monkeypatch):
    installed = {name: msgdef.find_msg_text(name) for name in ("std_msgs/msg/Header", "builtin_interfaces/msg/Time")}
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path))
    monkeypatch.setattr(sys, "prefix", str(tmp_path))
    for name, text in installed.items():
        assert msgdef.find_msg_text(name) == text  # the embedded copy is the installed text, byte for byte
    text = full_definition_text("ddpg_ros_msgs/msg/Observation")  # from the repo's ddpg_ros_msgs
    assert "MSG: std_msgs/Header" in text
    with pytest.raises(msgdef.MsgDefError, match="no .msg definition"):
        msgdef.find_msg_text("sensor_msgs/msg/JointState")


def test_rosbag2_style_text_for_a_standard_type_parses_back():
    text = full_definition_text("sensor_msgs/msg/JointState")
    definitions = parse_full_definition(text, "sensor_msgs/msg/JointState")
    assert set(definitions) == {"sensor_msgs/msg/JointState", "std_msgs/msg/Header", "builtin_interfaces/msg/Time"}
    assert [f.name for f in definitions["sensor_msgs/msg/JointState"].fields] == ["header", "name", "position", "velocity", "effort"]


def test_bulk_decoding_matches_rosbags_on_joint_states_and_rejects_string_sequences():
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    # JointState has a sequence of strings: outside the fast path, said so plainly.
    with pytest.raises(UnsupportedLayout, match="sequence of strings"):
        compile_layout(resolve_definitions(None, "sensor_msgs/msg/JointState"), "sensor_msgs/msg/JointState")
    # Imu: nested messages, float64 (8-byte alignment after a string), fixed arrays.
    Imu = store.types["sensor_msgs/msg/Imu"]
    Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    Quaternion, Vector3 = store.types["geometry_msgs/msg/Quaternion"], store.types["geometry_msgs/msg/Vector3"]
    rng = np.random.default_rng(1)
    blobs, covariances = [], []
    for i in range(50):
        cov = rng.standard_normal(9)
        covariances.append(cov)
        msg = Imu(header=Header(stamp=Time(sec=i, nanosec=7), frame_id="imu" * (i % 4)),
                  orientation=Quaternion(x=0.0, y=0.0, z=float(i), w=1.0), orientation_covariance=cov,
                  angular_velocity=Vector3(x=1.0, y=2.0, z=3.0), angular_velocity_covariance=cov,
                  linear_acceleration=Vector3(x=-1.0, y=-2.0, z=float(-i)), linear_acceleration_covariance=cov)
        blobs.append(bytes(store.serialize_cdr(msg, "sensor_msgs/msg/Imu")))
    ops = compile_layout(resolve_definitions(full_definition_text("sensor_msgs/msg/Imu"), "sensor_msgs/msg/Imu"), "sensor_msgs/msg/Imu")
    buf = np.frombuffer(b"".join(blobs), np.uint8)
    lengths = np.array([len(b) for b in blobs])
    decoded = decode_bulk(ops, buf, np.concatenate(([0], np.cumsum(lengths)[:-1])), lengths)
    assert decoded.valid.all()
    np.testing.assert_array_equal(decoded.columns["orientation.z"], np.arange(50.0))
    np.testing.assert_array_equal(decoded.columns["linear_acceleration.z"], -np.arange(50.0))
    np.testing.assert_array_equal(decoded.columns["angular_velocity_covariance"], np.array(covariances))
    assert decoded.strings["header.frame_id"].get(3) == "imuimuimu"


def test_cut_off_messages_are_flagged_not_misread():
    from helpers.bags_support import obs_cdr

    ops = compile_layout(resolve_definitions(None, "ddpg_ros_msgs/msg/Observation"), "ddpg_ros_msgs/msg/Observation")
    good = obs_cdr(0, 1)
    blobs = [good, good[:-3], good[:10], good]
    buf = np.frombuffer(b"".join(blobs), np.uint8)
    lengths = np.array([len(b) for b in blobs])
    decoded = decode_bulk(ops, buf, np.concatenate(([0], np.cumsum(lengths)[:-1])), lengths)
    assert decoded.valid.tolist() == [True, False, False, True]


def test_bag_layer_never_imports_rclpy():
    code = (
        "import sys; sys.modules['rclpy'] = None\n"  # any import of rclpy would now fail
        "import ddpg_ros.bags, ddpg_ros.bags.reader, ddpg_ros.bags.writer, ddpg_ros.bags.ingest\n"
        "assert not any(m.startswith('rclpy') and sys.modules[m] for m in sys.modules)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)
