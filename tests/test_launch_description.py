"""ddpg_ros.ros.launch_description and fleet_description: the launcher's description files, their
command-line overrides, and a fleet's expansion into robots."""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest
import yaml

from ddpg_ros.ros.fleet_description import (expand, fleet_specs, launch_arguments, make_missing_signing_keys,
                                            robots_only)
from ddpg_ros.ros.launch_description import (LaunchError, apply_overrides, command, parse_description,
                                             process_arguments)

ROOT = Path(__file__).resolve().parents[1]


def fleet():
    return parse_description(yaml.safe_load((ROOT / "launch" / "fleet.yaml").read_text()))


def test_overrides_set_typed_parameters_and_a_namespace_and_bad_descriptions_are_refused():
    specs = parse_description({"nodes": [{"executable": "sim_node", "parameters": {"env_id": "Pendulum-v1"}},
                                         {"executable": "policy_node"}]}).nodes
    apply_overrides(specs, ["sim_node.rate_hz=100.0", "sim_node.publish_clock=true", "policy_node.seed=3"], "/r1")
    assert specs[0].parameters == {"env_id": "Pendulum-v1", "rate_hz": 100.0, "publish_clock": True}
    assert specs[1].parameters == {"seed": 3}
    assert {s.namespace for s in specs} == {"/r1"}
    with pytest.raises(LaunchError, match="non-empty list"):
        parse_description({"nodes": []})
    with pytest.raises(LaunchError, match="unknown keys"):
        parse_description({"nodes": [{"executable": "x", "params": {}}]})
    with pytest.raises(LaunchError, match="share a name"):
        parse_description({"nodes": [{"executable": "x"}, {"executable": "x"}]})
    with pytest.raises(LaunchError, match="unknown top-level keys"):
        parse_description({"nodes": [{"executable": "x"}], "robot": 2})
    with pytest.raises(LaunchError, match="'robots' needs 'robot_nodes'"):
        parse_description({"nodes": [{"executable": "x"}], "robots": 2})
    with pytest.raises(LaunchError, match="unknown keys"):  # a process has options, not parameters
        parse_description({"nodes": [{"executable": "x"}], "processes": [{"executable": "y", "parameters": {}}]})


def test_the_fleet_expands_into_robots_with_their_own_namespaces_and_seeds(tmp_path):
    specs = expand(fleet(), ["sim_node.mode=lockstep", "policy_node.seed=10", "trainer.updates=300",
                             "recorder.output=run/bag"], None, "3", run="R")
    assert [s.label for s in specs] == [
        "/recorder", "/robot1/sim_node", "/robot1/policy_node", "/robot2/sim_node", "/robot2/policy_node",
        "/robot3/sim_node", "/robot3/policy_node", "trainer"]
    by_label = {s.label: s for s in specs}
    for k in (1, 2, 3):
        sim, policy = by_label[f"/robot{k}/sim_node"], by_label[f"/robot{k}/policy_node"]
        assert sim.group == policy.group == f"/robot{k}"
        assert sim.parameters["mode"] == "lockstep" and sim.parameters["seed"] == k
        assert policy.parameters["seed"] == 10 + k and policy.parameters["checkpoint"] == ""
        assert policy.parameters["actor_topic"] == "/ddpg_ros/actor"
        assert policy.parameters["trusted_keys"] == ["fleet/keys/learner.pub"]
        assert policy.parameters["actor_state"] == f"fleet/robot{k}/actor_state.json"  # $(robot): each its own
    recorder, trainer = by_label["/recorder"], by_label["trainer"]
    assert recorder.group == trainer.group == ""
    assert recorder.parameters["namespaces"] == ["/robot1", "/robot2", "/robot3"]
    # The trainer's options follow the entries they name, after --set.
    assert command(trainer, tmp_path)[1:] == [
        "bags", "--watch", "run/bag", "--env", "Pendulum-v1", "--out", "fleet/R/trainer",
        "--publish-actor", "/ddpg_ros/actor", "--signing-key", "fleet/keys/learner.key", "--seed", "0",
        "--updates", "300", "--export-every", "250", "--eval-every", "2000",
        "--no-progress", "--stop-status", "0"]
    # Each robot's node its own parameters file: the same name in every robot's namespace.
    files = {s.label: command(s, tmp_path)[-1] for s in specs if not s.process}
    assert len(set(files.values())) == 7
    assert yaml.safe_load(Path(files["/robot2/sim_node"]).read_text())["/**"]["ros__parameters"]["seed"] == 2
    assert [s.label for s in robots_only(specs)] == [s.label for s in specs if s.label.startswith("/robot")]


def test_a_fleet_namespace_holds_the_robots_and_the_description_default_is_its_robots():
    specs = expand(fleet(), [], "/lab2")
    assert [s.label for s in specs][:3] == ["/lab2/recorder", "/lab2/robot1/sim_node", "/lab2/robot1/policy_node"]
    assert specs[0].parameters["namespaces"] == ["/lab2/robot1", "/lab2/robot2"]  # fleet.yaml's robots: 2


def test_each_launch_writes_a_folder_of_its_own(monkeypatch):
    """The bag and the trainer's run are under fleet/$(run)/, the launch's start: a second launch
    never meets the first's (before, the fixed fleet/bag refused it, 'exists and is not an empty
    directory'). The robots' actor state and the key are kept across runs (replays of an earlier
    run are refused; the learner's versions go on above its key's, trainer.signed_versions)."""
    strftime = time.strftime
    monkeypatch.setattr(time, "strftime", lambda form: strftime(form, time.localtime(1798109102)))
    first = {s.label: s for s in expand(fleet(), [], None, "1")}
    monkeypatch.setattr(time, "strftime", lambda form: strftime(form, time.localtime(1798109103)))
    second = {s.label: s for s in expand(fleet(), [], None, "1")}
    run = strftime("%Y_%m_%d-%H_%M_%S", time.localtime(1798109102))
    assert re.fullmatch(r"20\d\d_\d\d_\d\d-\d\d_\d\d_\d\d", run)
    assert first["/recorder"].parameters["output"] == f"fleet/{run}/bag" == first["trainer"].options["watch"]
    assert first["trainer"].options["out"] == f"fleet/{run}/trainer"
    assert first["/robot1/policy_node"].parameters["actor_state"] == "fleet/robot1/actor_state.json"
    assert first["trainer"].options["signing_key"] == "fleet/keys/learner.key"  # the key pair is kept
    for label in ("/recorder", "trainer"):
        assert first[label] != second[label]


@pytest.mark.parametrize("robots", ["0", "-1", "two", "1.5", "", True])
def test_bad_robot_counts_are_refused_naming_the_argument(robots):
    with pytest.raises(LaunchError, match=f"robots must be an integer >= 1, got {robots!r}"):
        expand(fleet(), [], None, robots)


def test_fleet_description_mistakes_are_refused():
    loop = parse_description({"nodes": [{"executable": "sim_node"}]})
    with pytest.raises(LaunchError, match="--robots: this description has no robot_nodes"):
        expand(loop, [], None, "2")
    with pytest.raises(LaunchError, match="has a namespace"):
        expand(parse_description({"robot_nodes": [{"executable": "sim_node", "namespace": "/x"}]}), [])
    with pytest.raises(LaunchError, match="sim_node.seed must be an integer"):
        expand(parse_description({"robot_nodes": [{"executable": "sim_node", "parameters": {"seed": 1.5}}]}), [])
    with pytest.raises(LaunchError, match=r"\$\(nosuch.key\) names no value"):
        expand(parse_description({"robot_nodes": [{"executable": "a"}],
                                  "nodes": [{"executable": "b", "parameters": {"x": "$(nosuch.key)"}}]}), [])
    with pytest.raises(LaunchError, match="share a name"):  # --set could not tell them apart
        parse_description({"robot_nodes": [{"executable": "a"}], "processes": [{"executable": "a"}]})


def test_fleet_launch_arguments_are_the_description_and_start_what_the_launcher_starts():
    """fleet.launch.py's arguments (ros2 launch ... robots:=3 env_id:=...): defaults read from
    fleet.yaml, and their specs equal the launcher's with the matching --set."""
    arguments = {name: default for name, (default, _) in launch_arguments(fleet()).items()}
    assert arguments["robots"] == "2" and arguments["env_id"] == "Pendulum-v1" and arguments["trainer"] == "true"
    given = {**arguments, "robots": "3", "env_id": "HalfCheetah-v5", "rate_hz": "100", "seed": "5",
             "bag": "runs/f/bag"}
    launched = fleet_specs(fleet(), given, run="R")
    overrides = [f"{t}={v}" for t, v in [
        ("sim_node.env_id", "HalfCheetah-v5"), ("sim_node.rate_hz", "100"), ("sim_node.seed", "5"),
        ("policy_node.seed", "5"), ("trainer.seed", "5"), ("recorder.output", "runs/f/bag")]]
    assert launched == expand(fleet(), overrides, None, "3", run="R")
    trainer = launched[-1]
    assert trainer.options["env"] == "HalfCheetah-v5" and trainer.options["watch"] == "runs/f/bag"
    assert [s.parameters["seed"] for s in launched if s.name == "sim_node"] == [6, 7, 8]
    assert [s.label for s in fleet_specs(fleet(), {**given, "bag": arguments["bag"], "trainer": "false"})] == [
        s.label for s in launched if s.group]
    # The learner evaluates noise-free by default (fleet.yaml's 2000 updates); eval_every:=false: never.
    assert arguments["eval_every"] == "2000" and "--eval-every" in process_arguments(trainer)
    quiet = fleet_specs(fleet(), {**given, "eval_every": "false"})[-1]
    assert "--eval-every" not in process_arguments(quiet)
    assert fleet_specs(fleet(), {**given, "eval_every": "500"})[-1].options["eval_every"] == 500
    with pytest.raises(LaunchError, match="robots must be an integer >= 1, got '0'"):
        fleet_specs(fleet(), {**given, "robots": "0"})
    with pytest.raises(LaunchError, match="trainer must be true or false"):
        fleet_specs(fleet(), {**given, "trainer": "maybe"})
    # The learner's arguments with trainer:=false are refused (before, bag:= was ignored without a word).
    robots = {**arguments, "trainer": "false"}
    with pytest.raises(LaunchError, match=r"^bag:=f3/bag set the recorder or the trainer, and trainer:=false starts "
                                          r"neither \(they run on the learner's host\): leave it out"):
        fleet_specs(fleet(), {**robots, "bag": "f3/bag"})
    with pytest.raises(LaunchError, match=r"^trainer_out:=t, updates:=5 set .*leave them out"):
        fleet_specs(fleet(), {**robots, "trainer_out": "t", "updates": "5"})


def test_the_learners_key_pair_is_made_where_none_exists_and_never_overwritten(tmp_path):
    """The fleet's trainer signs with fleet/keys/learner.key: a launcher makes the pair before it
    starts anything where neither file exists, uses one that exists, and refuses to overwrite a
    .pub without its .key (a robots-only host's copy of the learner's); robots-only, it makes none."""
    from ddpg_ros.signing import load_signing_key, load_trusted_keys

    key = tmp_path / "keys" / "learner.key"
    specs = expand(fleet(), [f"trainer.signing_key={key}"], "/lab1", run="R")
    assert [s.parameters["actor_state"] for s in specs if s.name == "policy_node"] == [
        "fleet/lab1/robot1/actor_state.json", "fleet/lab1/robot2/actor_state.json"]
    assert make_missing_signing_keys(robots_only(specs)) == [] and not key.parent.exists()
    (made,) = make_missing_signing_keys(specs)
    key_id = load_signing_key(key).key_id
    assert f"made the key pair {key} and {key.with_suffix('.pub')} (key id {key_id})" in made
    assert list(load_trusted_keys([str(key.with_suffix(".pub"))])) == [key_id]
    assert make_missing_signing_keys(specs) == [] and load_signing_key(key).key_id == key_id  # kept as it is
    key.unlink()
    with pytest.raises(LaunchError, match="learner.pub exists; not overwriting"):
        make_missing_signing_keys(specs)
    with pytest.raises(LaunchError, match="name a NAME.key file"):
        make_missing_signing_keys(expand(fleet(), [f"trainer.signing_key={tmp_path / 'learner.pem'}"]))
