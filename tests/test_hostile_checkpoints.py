"""Policies as anyone on the ROS domain could craft them: every one is a CheckpointError with its
reason, found before anything is built from it, under a memory ceiling that a network built from
unchecked metadata (`hidden: [100000, 100000]` is 160 GB) would break."""

from __future__ import annotations

import contextlib
import json
import os
import resource

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ddpg_ros.ddpg.agent import DDPGAgent
from ddpg_ros.ddpg.checkpoint import (CheckpointError, PolicyMeta, load_policy, load_policy_bytes, load_training,
                                      save_policy, save_training)
from ddpg_ros.ddpg.config import make_config
from ddpg_ros.ddpg.limits import MAX_POLICY_BYTES

CEILING_BYTES = 512 << 20  # what one refusal may add to the process's address space


@contextlib.contextmanager
def memory_ceiling(extra: int = CEILING_BYTES):
    """The address space capped at its present size plus `extra` (RLIMIT_AS), then restored: an
    allocation beyond fails at once instead of taking the machine's memory."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    with open("/proc/self/status") as status:
        size_kb = next(int(line.split()[1]) for line in status if line.startswith("VmSize:"))
    resource.setrlimit(resource.RLIMIT_AS, (size_kb * 1024 + extra, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def refusal(data: bytes, expected: tuple[int, int] | None = None) -> str:
    """The CheckpointError's reason for `data`, under the memory ceiling; any other outcome fails."""
    with memory_ceiling(), pytest.raises(CheckpointError) as caught:
        load_policy_bytes(data, "crafted", *([expected] if expected else []))
    reason = str(caught.value)
    assert "\n" not in reason and reason.startswith("crafted"), reason
    return reason


def _meta(config, obs_dim=3, act_dim=1) -> PolicyMeta:
    return PolicyMeta(env_id="Pendulum-v1", obs_dim=obs_dim, act_dim=act_dim, action_low=[-2.0] * act_dim,
                      action_high=[2.0] * act_dim, config=config)


def policy_bytes(tmp_path, preset: str = "modern", **config) -> bytes:
    meta = _meta(make_config(preset, network={"hidden": (8, 8)}, **config))
    path = tmp_path / f"actor-{preset}.safetensors"
    save_policy(path, DDPGAgent(3, 1, meta.config, seed=0).actor, meta)
    return path.read_bytes()


def split(data: bytes) -> tuple[dict, bytes]:
    """A safetensors file's header (its JSON) and the bytes after it."""
    length = int.from_bytes(data[:8], "little")
    return json.loads(data[8:8 + length]), data[8 + length:]


def joined(header: dict, body: bytes) -> bytes:
    text = json.dumps(header).encode()
    return len(text).to_bytes(8, "little") + text + body


def with_metadata(data: bytes, edit) -> bytes:
    """`data` with its ddpg_ros metadata replaced by `edit(metadata dict)` (a JSON text)."""
    header, body = split(data)
    header["__metadata__"]["ddpg_ros"] = edit(json.loads(header["__metadata__"]["ddpg_ros"]))
    return joined(header, body)


def config_edit(**network):
    return lambda m: json.dumps({**m, "config": {**m["config"], "network": {**m["config"]["network"], **network}}})


METADATA_CASES = {
    "a JSON list": (lambda m: json.dumps([m]), "a JSON list, not an object"),
    "obs_dim Infinity": (lambda m: json.dumps(m).replace('"obs_dim": 3', '"obs_dim": Infinity'), "not finite"),
    "obs_dim 1e999": (lambda m: json.dumps(m).replace('"obs_dim": 3', '"obs_dim": 1e999'), "not finite"),
    "obs_dim NaN bound": (lambda m: json.dumps({**m, "action_low": [float("nan")]}), "not finite"),
    "obs_dim huge": (lambda m: json.dumps({**m, "obs_dim": 10**12}), "obs_dim must be an integer in [1, 65536]"),
    "obs_dim text": (lambda m: json.dumps({**m, "obs_dim": "3"}), "obs_dim must be an integer"),
    "obs_dim true": (lambda m: json.dumps({**m, "obs_dim": True}), "obs_dim must be an integer"),
    "act_dim 0": (lambda m: json.dumps({**m, "act_dim": 0}), "act_dim must be an integer in [1, 1024]"),
    "hidden text": (config_edit(hidden=["a"]), "hidden must be a list of integers"),
    "hidden -1": (config_edit(hidden=[-1]), "--hidden needs 1 to 16 layers, each 1 to 16384 wide"),
    "hidden 0": (config_edit(hidden=[0, 8]), "--hidden needs 1 to 16 layers"),
    "hidden empty": (config_edit(hidden=[]), "--hidden needs 1 to 16 layers"),
    "hidden 100000": (config_edit(hidden=[100000, 100000]), "each 1 to 16384 wide"),
    "hidden 10**30": (config_edit(hidden=[10**30]), "each 1 to 16384 wide"),
    "64 layers": (config_edit(hidden=[8] * 64), "1 to 16 layers"),
    "too many weights": (config_edit(hidden=[16384] * 16), "more than the 4194304 a policy file holds"),
    "critic layer -1": (config_edit(critic_action_layer=-1), "joins the action at the critic's hidden layer 0"),
    "network text": (lambda m: json.dumps({**m, "config": {"network": "wide"}}), "network must be a JSON object"),
    "config list": (lambda m: json.dumps({**m, "config": [1]}), "config must be a JSON object"),
    "unknown field": (lambda m: json.dumps({**m, "config": {**m["config"], "x": 1}}), "unknown fields ['x']"),
    "lr infinite": (lambda m: json.dumps({**m, "config": {**m["config"], "actor_lr": 1e999}}), "not finite"),
    "noise unknown": (lambda m: json.dumps({**m, "config": {**m["config"], "noise": "pink"}}), "unknown noise"),
    "env ~nouser": (lambda m: json.dumps({**m, "env_id": "~nosuchuser_ddpg/x.yaml"}), "no such user's home folder"),
    "env NUL": (lambda m: json.dumps({**m, "env_id": "a\x00.yaml"}), "env_id holds a control character"),
    "env newline": (lambda m: json.dumps({**m, "env_id": "Pendulum-v1\nERROR"}), "control character"),
    "env number": (lambda m: json.dumps({**m, "env_id": 7}), "env_id must be a string"),
    "env empty": (lambda m: json.dumps({**m, "env_id": ""}), "env_id must be a string of 1 to 4096"),
    "env huge": (lambda m: json.dumps({**m, "env_id": "E" * 5000}), "env_id must be a string of 1 to 4096"),
    "bounds swapped": (lambda m: json.dumps({**m, "action_low": [3.0]}), "an action_low above its action_high"),
    "bounds text": (lambda m: json.dumps({**m, "action_low": ["-2"]}), "action_low must hold numbers"),
    "bounds object": (lambda m: json.dumps({**m, "action_high": {"0": 2}}), "do not have act_dim=1 entries"),
    "step negative": (lambda m: json.dumps({**m, "step": -1}), "step must be an integer in [0, "),
    "eval_return text": (lambda m: json.dumps({**m, "eval_return": "good"}), "eval_return must be a number"),
    "kind list": (lambda m: json.dumps({**m, "kind": ["x"] * 1000}), "holds a ['x', "),
    "deep nesting": (lambda m: "[" * 100_000 + "]" * 100_000, "nests deeper than Python's JSON parser goes"),
    "no metadata": (lambda m: "", "is not JSON"),
}


@pytest.mark.parametrize("edit, reason", METADATA_CASES.values(), ids=METADATA_CASES.keys())
def test_crafted_metadata_is_refused_before_anything_is_built(tmp_path, edit, reason):
    assert reason in refusal(with_metadata(policy_bytes(tmp_path), edit))


def _header_edit(name: str, **entry):
    def edit(header: dict) -> dict:
        header[name] = {**header[name], **entry}
        return header
    return edit


HEADER_CASES = {
    "huge shape": (_header_edit("actor.body.0.weight", shape=[100000, 100000]),
                   "actor.body.0.weight: file F32 (100000, 100000) vs model F32 (8, 3)"),
    "float shape": (_header_edit("actor.body.0.weight", shape=[8.0, 3]), "wrong shapes"),
    "float64": (_header_edit("actor.body.0.weight", dtype="F64"), "file F64 (8, 3) vs model F32 (8, 3)"),
    "entry text": (lambda h: {**h, "actor.body.0.bias": "x"}, "actor.body.0.bias: file 'x' vs model"),
    "missing": (lambda h: {k: v for k, v in h.items() if k != "actor.body.3.bias"}, "missing ['actor.body.3.bias']"),
    "unexpected": (lambda h: {**h, "actor.extra": h["actor.body.0.bias"]}, "unexpected ['actor.extra']"),
    "offsets past the end": (_header_edit("actor.body.6.bias", data_offsets=[0, 1 << 40]), "truncated or corrupt"),
    "metadata list": (lambda h: {**h, "__metadata__": [1]}, "__metadata__ is a JSON list"),
    "no ddpg_ros": (lambda h: {**h, "__metadata__": {}}, "no 'ddpg_ros' metadata"),
}


@pytest.mark.parametrize("edit, reason", HEADER_CASES.values(), ids=HEADER_CASES.keys())
def test_a_header_that_disagrees_with_its_metadata_is_refused_unloaded(tmp_path, edit, reason):
    header, body = split(policy_bytes(tmp_path))
    assert reason in refusal(joined(edit(header), body))


@pytest.mark.parametrize("data, reason", [
    (b"", "0 bytes, fewer than a header length's 8"),
    (b"\x10\x00\x00", "3 bytes"),
    ((1 << 63).to_bytes(8, "little") + b"{}", "a header of 9223372036854775808 bytes in a file of 10"),
    ((2).to_bytes(8, "little") + b"[]", "the header is a JSON list"),
    ((4).to_bytes(8, "little") + b"{x}\xff", "the header is not JSON"),
], ids=["empty", "3 bytes", "length 2**63", "list", "not JSON"])
def test_truncated_and_malformed_headers_are_refused(data, reason):
    assert reason in refusal(data)


def test_a_truncated_body_is_refused_after_the_header_checks(tmp_path):
    data = policy_bytes(tmp_path)
    assert "truncated or corrupt safetensors" in refusal(data[:-4])


@pytest.mark.parametrize("preset, tensor, value, reason", [
    ("modern", "actor.body.0.weight", float("nan"), "tensor actor.body.0.weight holds NaN or infinite values"),
    ("modern", "actor.body.3.bias", float("inf"), "holds NaN or infinite values"),
    ("paper", "actor.input_norm.running_var", -1.0, "tensor actor.input_norm.running_var holds a negative variance"),
    ("normalized", "actor.obs_scale.std", 0.0, "actor.obs_scale.std holds a standard deviation that is not above 0"),
], ids=["nan weight", "inf bias", "negative variance", "zero std"])
def test_weights_that_give_nan_actions_are_refused(tmp_path, preset, tensor, value, reason):
    config = {"normalized": {"preset": "modern", "network": {"hidden": (8, 8), "normalize_observations": True}}}
    meta = _meta(make_config(**config.get(preset, {"preset": preset, "network": {"hidden": (8, 8)}})))
    actor = DDPGAgent(3, 1, meta.config, seed=0).actor
    with torch.no_grad():
        actor.state_dict()[tensor.removeprefix("actor.")].view(-1)[0] = value
    save_policy(tmp_path / "actor.safetensors", actor, meta)
    assert reason in refusal((tmp_path / "actor.safetensors").read_bytes())


def test_other_dimensions_than_expected_are_refused_before_anything_is_built(tmp_path):
    data = policy_bytes(tmp_path)
    assert "an actor for obs_dim=3, act_dim=1; expected obs_dim=17, act_dim=6" in refusal(data, (17, 6))
    assert load_policy_bytes(data, "crafted", (3, 1))[1].obs_dim == 3
    huge = with_metadata(data, config_edit(hidden=[16384] * 16))
    assert "expected obs_dim=17" in refusal(huge, (17, 6))  # the dimensions are checked first


def test_files_that_are_not_regular_or_too_large_are_refused_unread(tmp_path):
    fifo, large = tmp_path / "fifo", tmp_path / "large.safetensors"
    os.mkfifo(fifo)
    with open(large, "wb") as f:
        f.truncate(MAX_POLICY_BYTES + 1)  # sparse: nothing written
    cases = {"/dev/zero": "a character device", str(tmp_path): "a directory", str(fifo): "a FIFO",
             "~nosuchuser_ddpg/actor.safetensors": "no such user's home folder",
             str(large): f"{MAX_POLICY_BYTES + 1} bytes, more than the {MAX_POLICY_BYTES} allowed"}
    for path, reason in cases.items():
        with memory_ceiling(), pytest.raises(CheckpointError, match="cannot read checkpoint") as caught:
            load_policy(path)
        assert reason in str(caught.value), path


def test_a_training_file_asking_for_huge_networks_is_refused_before_the_agent_is_built(tmp_path):
    config = make_config("modern", network={"hidden": (8, 8)})
    agent = DDPGAgent(3, 1, config, seed=0)
    path = tmp_path / "checkpoint.safetensors"
    save_training(path, agent, _meta(config), {"step": 0})
    path.write_bytes(with_metadata(path.read_bytes(), config_edit(hidden=[16384] * 16)))
    with memory_ceiling(), pytest.raises(CheckpointError, match="more than the 4194304 a policy file holds"):
        load_training(path)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_damaged_policy_loads_or_is_a_checkpoint_error(tmp_path, data):
    """Bytes flipped, the file cut, or a metadata field set to any JSON value: only a CheckpointError
    or an actor comes out, never another exception."""
    good = policy_bytes(tmp_path)
    how = data.draw(st.sampled_from(["flip", "cut", "field"]))
    if how == "flip":
        at = data.draw(st.integers(0, len(good) - 1))
        damaged = good[:at] + bytes([data.draw(st.integers(0, 255))]) + good[at + 1:]
    elif how == "cut":
        damaged = good[:data.draw(st.integers(0, len(good) - 1))]
    else:
        key = data.draw(st.sampled_from(["env_id", "obs_dim", "act_dim", "action_low", "config", "step", "kind"]))
        leaves = st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8)
        json_values = st.recursive(leaves, lambda inner: st.lists(inner, max_size=4)
                                   | st.dictionaries(st.text(max_size=4), inner, max_size=4), max_leaves=8)
        value = data.draw(json_values)
        damaged = with_metadata(good, lambda m: json.dumps({**m, key: value}))
    with memory_ceiling():
        try:
            load_policy_bytes(damaged, "fuzzed")
        except CheckpointError as exc:
            assert "\n" not in str(exc)
