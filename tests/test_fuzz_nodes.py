"""Fuzzing the nodes as a host on the domain would (issue 34): hypothesis generates and mutates
ddpg_ros_msgs/Policy messages for a real policy_node that trusts one key, and hostile values for
every live parameter of sim_node, policy_node and the recorder. Each node is still answering
afterwards, with its good actor, and its resident memory grew by less than 100 MB.

The examples are drawn afresh each run (no database, no fixed seed): a failure names its example."""

from __future__ import annotations

import json
import struct
import time
from pathlib import Path

import numpy as np
import pytest
from ddpg_ros_msgs.msg import Action, Observation
from ddpg_ros_msgs.msg import Policy as PolicyMessage
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ddpg_ros.ddpg.checkpoint import CheckpointError, load_policy_bytes
from ddpg_ros.ros import loop_qos
from ddpg_ros.signing import generate_keys, load_signing_key
from helpers.policy_messages import message
from helpers.ros_testing import Parameters, Probe, make_checkpoint

pytestmark = pytest.mark.timeout(300)
ENV = "Pendulum-v1"
TOPIC = "/fuzz/actor"
MESSAGES = 500
MAX_GROWTH_MB = 100
FUZZ = settings(max_examples=MESSAGES, deadline=None, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                       HealthCheck.data_too_large, HealthCheck.filter_too_much])
# ROS strings are UTF-8 without NUL: what a publisher can put on the wire at all.
TEXT = st.text(alphabet=st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=60)


def resident_mb(pid: int) -> float:
    status = Path(f"/proc/{pid}/status").read_text()
    return int(next(line.split()[1] for line in status.splitlines() if line.startswith("VmRSS:"))) / 1024


class ActorFuzzer:
    """A probe that sends Policy messages to one policy_node and waits until each is refused (its
    ERROR line), so none is overwritten unread in the node's depth-1 queue."""

    def __init__(self, probe: Probe, node, signing_key, good: bytes):
        self.probe, self.node, self.key, self.good = probe, node, signing_key, good
        self.publisher = probe.node.create_publisher(PolicyMessage, TOPIC, loop_qos.ACTOR_QOS)
        self.sent, self.refused, self.log_read = 0, 0, 0
        self.version = 1000  # above the good actor's, so a signed message passes the version check

    def message(self, data: bytes, sign: bool) -> PolicyMessage:
        self.version += 1
        return message(data, self.version, self.key if sign else None, ENV)

    def send(self, msg: PolicyMessage) -> None:
        self.publisher.publish(msg)  # the probe need not spin: DDS's threads deliver it
        self.sent += 1
        end = time.monotonic() + 20
        while self._refusals() < self.sent:
            assert time.monotonic() < end, f"no refusal of message {self.sent} in 20 s:\n{self.node.log()[-2000:]}"
            time.sleep(0.001)

    def _refusals(self) -> int:
        """The node's 'actor refused' lines so far, reading only what its log gained since last time."""
        with open(self.node.log_path, "rb") as log:
            log.seek(self.log_read)
            new = log.read()
        complete = new.rfind(b"\n") + 1  # a line still being written is read next time
        self.refused += new[:complete].count(b"actor refused")
        self.log_read += complete
        return self.refused


def crafted_safetensors(header: dict, payload: bytes) -> bytes:
    text = json.dumps(header).encode()
    return struct.pack("<Q", len(text)) + text + payload


def signed_payloads(good: bytes):
    """Policy files a key holder might sign by mistake: the good one cut, with bytes flipped,
    NaN weights, or a header of the attacker's (huge shapes, a claimed length past the end)."""
    header_len = struct.unpack("<Q", good[:8])[0]
    header = json.loads(good[8:8 + header_len])
    truncated = st.integers(0, len(good) - 1).map(lambda n: good[:n])
    flipped = st.tuples(st.integers(0, 8 + header_len - 1), st.integers(1, 255)).map(  # the header's bytes
        lambda f: good[:f[0]] + bytes([good[f[0]] ^ f[1]]) + good[f[0] + 1:])
    huge = st.sampled_from([k for k in header if k != "__metadata__"]).flatmap(lambda name: st.lists(
        st.integers(0, 2 ** 40), min_size=1, max_size=4).map(
        lambda shape: crafted_safetensors({**header, name: {**header[name], "shape": shape}}, good[8 + header_len:])))
    claimed = st.integers(len(good), 2 ** 63).map(lambda n: struct.pack("<Q", n) + good[8:])
    # A cut or a flipped header byte may leave a valid file: only those the library refuses are
    # sent. Huge shapes and NaN weights must be refused whatever the library says.
    damaged = st.one_of(truncated, flipped, claimed).filter(refused_by_the_library)
    return st.one_of(damaged, huge, st.just(nan_weights(good, header, header_len)))


def nan_weights(good: bytes, header: dict, header_len: int) -> bytes:
    name = next(k for k in header if k != "__metadata__")
    start = 8 + header_len + header[name]["data_offsets"][0]
    return good[:start] + np.float32(np.nan).tobytes() + good[start + 4:]


def random_fields() -> dict:
    return {"version": st.integers(0, 2 ** 64 - 1), "env_id": TEXT, "sha256": TEXT, "key_id": TEXT,
            "signature": st.binary(max_size=80)}


def same(value, field_value) -> bool:
    return bytes(value) == bytes(field_value) if isinstance(value, bytes) else value == field_value


def refused_by_the_library(data: bytes) -> bool:
    try:
        load_policy_bytes(data, "fuzz")
    except CheckpointError:
        return True
    return False


@pytest.fixture
def fuzzed_policy(tmp_path, ros):
    _, pub = generate_keys(tmp_path / "keys", "learner")
    key = load_signing_key(tmp_path / "keys" / "learner.key")
    good_path = make_checkpoint(tmp_path / "actor.safetensors", ENV, seed=1)
    node = ros.node("policy_node", {"checkpoint": str(good_path), "actor_topic": TOPIC,
                                    "trusted_keys": [str(pub)], "max_observation_age": 0.0,
                                    "housekeeping_period": 0.005})  # actors are served in slack time
    probe = ros.probe()
    answers = probe.record(Action, "action")
    observations = probe.publisher(Observation, "observation")

    def answer_version() -> int:
        seen = len(answers)
        msg = Observation(observation=[1.0, 0.0, 0.0], step=seen, episode=0)
        msg.header.frame_id = ENV
        probe.spin_until(lambda: (observations.publish(msg), probe.spin_for(0.05), len(answers) > seen)[-1], 30,
                         "an answer from policy_node")
        return answers[-1][1].policy_version

    return ActorFuzzer(probe, node, key, Path(good_path).read_bytes()), answer_version


def test_policy_node_refuses_every_fuzzed_actor_and_keeps_answering_with_its_own(fuzzed_policy):
    fuzzer, answer_version = fuzzed_policy
    version, rss_before = answer_version(), resident_mb(fuzzer.node.proc.pid)
    good = fuzzer.good

    @FUZZ
    @given(st.data())
    def one_message(data):
        family = data.draw(st.sampled_from(["random", "one_field_changed", "signed_payload"]))
        if family == "random":
            msg = fuzzer.message(data.draw(st.binary(max_size=4096)), sign=False)
            for field, value in random_fields().items():
                setattr(msg, field, data.draw(value))
        elif family == "one_field_changed":  # a good signed actor, one field changed after signing
            msg = fuzzer.message(good, sign=True)
            field, values = data.draw(st.sampled_from(sorted(random_fields().items())))
            setattr(msg, field, data.draw(values.filter(lambda v: not same(v, getattr(msg, field)))))
        else:
            payload = data.draw(signed_payloads(good))
            msg = fuzzer.message(payload, sign=True)
        fuzzer.send(msg)

    one_message()
    assert fuzzer.sent >= MESSAGES
    assert answer_version() == version  # its own actor, still answering
    log = fuzzer.node.log()
    assert "Traceback" not in log and log.count("actor refused") == fuzzer.sent
    assert resident_mb(fuzzer.node.proc.pid) - rss_before < MAX_GROWTH_MB


def hostile_values(type_name: str):
    """Values of a parameter's own type that someone on the domain might send, and of others."""
    numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([1e300, -1e300, 5e-324]))
    paths = st.sampled_from(["/dev/zero", "/", "~nosuchuser_ddpg/x", "/proc/self/fd/0", "x" * 5000, "../../etc"])
    own = {"double": numbers, "string": st.one_of(TEXT, paths), "integer": st.integers(-2 ** 63, 2 ** 63 - 1),
           "bool": st.booleans()}.get(type_name, st.lists(TEXT, max_size=3))
    return st.one_of(own, st.integers(-2 ** 63, 2 ** 63 - 1), st.booleans(), st.lists(st.floats(), max_size=3), TEXT)


def live_specs(params_class) -> dict:
    return {spec.name: spec for spec in params_class.specs() if spec.live}


def test_every_live_parameter_takes_hostile_values_and_the_loop_answers_after(tmp_path, ros):
    from policy_node.parameters import PolicyParameters
    from recorder.parameters import RecorderParameters
    from sim_node.parameters import SimParameters

    checkpoint = make_checkpoint(tmp_path / "actor.safetensors", ENV)
    nodes = {"/sim_node": ros.node("sim_node", {"env_id": ENV, "mode": "realtime", "rate_hz": 50.0}),
             "/policy_node": ros.node("policy_node", {"checkpoint": str(checkpoint), "housekeeping_period": 0.005}),
             "/recorder": ros.node("recorder", {"output": str(tmp_path / "bag")})}
    probe = ros.probe()
    clients = {name: Parameters(probe, name) for name in nodes}
    specs = {"/sim_node": live_specs(SimParameters), "/policy_node": live_specs(PolicyParameters),
             "/recorder": {spec.name: spec for spec in RecorderParameters.specs()}}  # none live: all refused
    before = {name: dict(zip(specs[name], clients[name].get(*specs[name]))) for name in nodes}
    tried = []

    @settings(max_examples=300, deadline=None, database=None,
              suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
    @given(st.data())
    def one_change(data):
        node = data.draw(st.sampled_from(sorted(nodes)))
        name = data.draw(st.sampled_from(sorted(specs[node])))
        value = data.draw(hostile_values(specs[node][name].type_name))
        clients[node].set(**{name: value})
        tried.append((node, name, value))
        assert all(process.proc.poll() is None for process in nodes.values()), (node, name, value)

    one_change()
    for name, values in before.items():  # back to working values: what runs after is the node's own
        if name != "/recorder":
            assert all(r.successful for r in clients[name].set(**{k: v for k, v in values.items() if v is not None}))
    answers, observations = probe.record(Action, "action"), probe.record(Observation, "observation")
    probe.spin_until(lambda: len(answers) >= 20 and len(observations) >= 20, 30, "the loop stepping after the fuzz")
    assert len(tried) >= 300
    for process in nodes.values():
        assert process.stop() == 0, process.log()[-3000:]
        assert "Traceback" not in process.log()
