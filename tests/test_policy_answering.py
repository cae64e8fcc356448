"""policy_node's core in-process (policy_node.actor_keeper and policy_node.responder, no node):
what is answered and with what, what is not and how it is counted, the actor swapped by
reloads and live changes only whole, and stale input."""

from __future__ import annotations

import dataclasses
import logging
import shutil

import numpy as np
import pytest
from ddpg_ros_msgs.msg import Observation

from ddpg_ros.ddpg.action_scaler import ActionScaler
from ddpg_ros.ddpg.checkpoint import load_policy, save_policy
from ddpg_ros.ddpg.policy import Policy
from ddpg_ros.errors import ConfigError
from ddpg_ros.interface.messages import MISSING_JOINT, NON_FINITE, TERMINAL, TOO_OLD, WRONG_SIZE, Rejected
from ddpg_ros.task.env import current_digest
from policy_node.actor_keeper import ActorKeeper
from policy_node.exploration import Exploration
from policy_node.parameters import PolicyParameters
from policy_node.action_bounds import LocalBounds
from policy_node.responder import ACTOR_BOUNDS, NO_ACTOR, NON_FINITE_ACTION, Responder
from tests.helpers.odd_actors import nan_prone, policy_message, with_bounds
from tests.helpers.ros_testing import ROOT, make_checkpoint

ENV = "Pendulum-v1"  # obs_dim 3, act_dim 1, actions in [-2, 2]
NOW_NS = 1_700_000_000 * 1_000_000_000  # the clock the stamps are compared with


def _core(params: PolicyParameters) -> tuple[ActorKeeper, Responder]:
    """The keeper of the actor and the responder that answers with it, as the node makes them."""
    logger = logging.getLogger("policy_core")
    actors = ActorKeeper(params, logger)
    return actors, Responder(actors, logger, lambda: NOW_NS)


def _configured(checkpoint, **values) -> tuple[ActorKeeper, Responder]:
    actors, responder = _core(PolicyParameters.defaults(checkpoint=str(checkpoint), **values))
    actors.use(actors.load())
    return actors, responder


def _action(responder: Responder, msg) -> np.ndarray | None:
    reply = responder.respond(msg)
    return None if reply is None else reply.action


def _observation(values, episode=0, step=0, age_s=0.0, env_id=ENV, terminated=False) -> Observation:
    msg = Observation()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(NOW_NS - int(age_s * 1e9), 1_000_000_000)
    msg.header.frame_id = env_id
    msg.episode, msg.step, msg.terminated = episode, step, terminated
    msg.observation = [float(v) for v in values]
    return msg


def _errors(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]


@pytest.fixture
def actor_file(tmp_path):
    return make_checkpoint(tmp_path / "actor.safetensors", ENV, seed=1)


def test_an_observation_is_answered_with_the_actors_action_counted_and_timed(actor_file):
    actors, responder = _configured(actor_file)
    policy = Policy.load(actor_file)
    for step, obs in enumerate(np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)):
        reply = responder.respond(_observation(obs, step=step))
        np.testing.assert_allclose(reply.action, policy(obs), atol=1e-6)
        assert (reply.version, reply.exploratory) == (1, False)
    assert responder.skipped == {} and responder.answered == 5
    assert responder.compute.count == responder.inference.count == 5
    assert actors.statistics()["policy_version"] == 1 and actors.statistics()["env_id"] == ENV


def test_bad_observations_are_not_answered_and_counted_by_reason(actor_file, caplog):
    _, responder = _configured(actor_file, max_observation_age=0.5)
    caplog.set_level(logging.INFO)
    assert responder.respond(_observation([0.1, 0.2, 0.3], age_s=0.4)) is not None  # young enough
    bad = [_observation([0.1, 0.2, 0.3], terminated=True), _observation([0.1, 0.2, 0.3], age_s=0.6),
           _observation([0.1, 0.2]), _observation([0.1, float("nan"), 0.3])]
    assert [responder.respond(msg) for msg in bad] == [None] * 4
    assert responder.skipped == {TERMINAL: 1, TOO_OLD: 1, WRONG_SIZE: 1, NON_FINITE: 1}
    assert responder.not_answered == 3 and responder.answered == responder.inference.count == 1
    errors = _errors(caplog)  # one line per fault, none for the episode's end
    assert len(errors) == 3 and "0.600 s old" in errors[0] and "has 2 values" in errors[1]
    assert "NaN/inf" in errors[2]


def test_a_flood_of_bad_observations_logs_one_line_a_second_per_reason(actor_file, caplog):
    _, responder = _configured(actor_file)
    caplog.set_level(logging.INFO)
    for step in range(50):
        responder.respond(_observation([float("inf"), 0.0, 0.0], step=step))
    responder.respond(_observation([0.0, 0.0]))
    assert responder.skipped == {NON_FINITE: 50, WRONG_SIZE: 1}
    assert len(_errors(caplog)) == 2


def test_no_age_limit_answers_observations_of_any_age(actor_file):
    _, responder = _configured(actor_file, max_observation_age=0.0)
    assert responder.respond(_observation([0.1, 0.2, 0.3], age_s=3600.0)) is not None


class _Composer:
    """A Composer's part that the responder calls: each compose() the next of `composed`."""

    def __init__(self, *composed):
        self.composed = list(composed)

    def compose(self, now: float) -> np.ndarray:
        made = self.composed.pop(0)
        if isinstance(made, Rejected):
            raise made
        return made


def test_a_composed_observation_is_answered_in_the_interfaces_bounds_and_a_rejected_one_counted(actor_file):
    actors, responder = _core(PolicyParameters.defaults(actor_topic="/actors"))
    obs = np.array([0.1, 0.2, 0.3], np.float32)
    assert actors.load() is None and responder.respond_composed(_Composer(obs), None) is None  # no actor yet
    assert actors.change(dataclasses.replace(actors.params, checkpoint=str(actor_file))) is None
    actors.use(actors.load())
    composer = _Composer(obs, Rejected(MISSING_JOINT, "joint(s) ['pole'] missing"))
    reply = responder.respond_composed(composer, ActionScaler(np.array([-1.0]), np.array([1.0])))
    np.testing.assert_allclose(reply.action, Policy.load(actor_file)(obs) / 2, atol=1e-6)  # the actor's are +-2
    assert responder.respond_composed(composer, None) is None
    assert responder.skipped == {NO_ACTOR: 1, MISSING_JOINT: 1} and responder.not_answered == 1
    assert responder.answered == responder.compute.count == 1


def test_the_last_action_is_composed_in_and_reset_at_each_episode_start(tmp_path):
    path = make_checkpoint(tmp_path / "actor.safetensors", ENV, seed=2, last_action_in_observation=True)
    (_, responder), policy = _configured(path), Policy.load(path)
    first, second = np.array([0.5, -0.5, 1.0], np.float32), np.array([-0.2, 0.3, -1.5], np.float32)

    def expected(obs, last):  # the normalised last action, as envs.LastActionInObservation composes it
        return policy(np.concatenate([obs, last]).astype(np.float32))

    a0 = _action(responder, _observation(first, episode=0))
    np.testing.assert_allclose(a0, expected(first, np.zeros(1)), atol=1e-6)
    last = policy.normalised_action(np.concatenate([first, np.zeros(1)]).astype(np.float32))
    np.testing.assert_allclose(_action(responder, _observation(second, episode=0, step=1)),
                               expected(second, last), atol=1e-6)
    np.testing.assert_allclose(_action(responder, _observation(second, episode=1)),
                               expected(second, np.zeros(1)), atol=1e-6)


def test_a_live_checkpoint_change_to_a_bad_file_is_refused_and_the_running_actor_stays(actor_file, tmp_path):
    actors, responder = _configured(actor_file)
    running, params = actors.actor, actors.params
    broken = tmp_path / "broken.safetensors"
    broken.write_bytes(b"not a checkpoint")
    other_env = make_checkpoint(tmp_path / "cheetah.safetensors", "HalfCheetah-v5")
    for path in (broken, other_env, ""):
        reason = actors.change(dataclasses.replace(params, checkpoint=str(path)))
        assert reason and (reason.startswith(f"checkpoint not loaded, keeping {actor_file}")
                           or reason == "checkpoint must name an actor file"), reason
        assert actors.actor is running and actors.params is params
    obs = np.array([0.1, 0.2, 0.3], np.float32)
    np.testing.assert_allclose(_action(responder, _observation(obs)), Policy.load(actor_file)(obs), atol=1e-6)


def test_a_live_checkpoint_change_answers_with_the_new_actor_as_the_next_version(actor_file, tmp_path):
    actors, responder = _configured(actor_file)
    new_file = make_checkpoint(tmp_path / "new.safetensors", ENV, seed=7)
    new_params = dataclasses.replace(actors.params, checkpoint=str(new_file))
    assert actors.change(new_params) is None
    assert actors.params is new_params and actors.policy_version == 2
    obs = np.array([0.1, 0.2, 0.3], np.float32)
    reply = responder.respond(_observation(obs))
    np.testing.assert_allclose(reply.action, Policy.load(new_file)(obs), atol=1e-6)
    assert reply.version == 2


def test_an_exploration_change_builds_a_new_exploration_seeded_per_policy_version(actor_file):
    actors, responder = _configured(actor_file, seed=5)
    policy = actors.actor.policy
    assert actors.change(dataclasses.replace(actors.params, exploration="gaussian", exploration_sigma=0.3)) is None
    assert actors.actor.policy is policy and actors.actor.exploration.kind == "gaussian"
    observations = np.random.default_rng(1).normal(size=(4, 3)).astype(np.float32)

    def assert_explores_as(seed):
        twin = Exploration("gaussian", 0.3, policy, seed=seed)
        for step, obs in enumerate(observations):
            reply = responder.respond(_observation(obs, step=step))
            np.testing.assert_allclose(reply.action, policy.scaler.to_env(twin(obs, 0)), atol=1e-6)
            assert reply.exploratory

    assert_explores_as(5 + 1)  # seed + policy version
    assert actors.reload()[0] and actors.policy_version == 2
    assert_explores_as(5 + 2)
    running = actors.actor
    reason = actors.change(dataclasses.replace(actors.params, exploration="ou", exploration_sigma=0.0))
    assert "exploration_sigma must be > 0" in reason and actors.actor is running


def test_a_reload_that_fails_keeps_the_running_version(actor_file):
    actors, _ = _configured(actor_file)
    running = actors.actor
    actor_file.write_bytes(b"truncated")
    ok, text = actors.reload()
    assert not ok and text.startswith("reload failed, keeping policy version 1")
    assert actors.actor is running and actors.statistics()["reload_failures"] == 1


def test_changes_before_configure_are_what_the_next_load_uses(actor_file, tmp_path):
    actors, _ = _core(PolicyParameters.defaults())
    with pytest.raises(ConfigError, match="'checkpoint' is required"):
        actors.load()
    assert actors.reload() == (False, "not configured: the checkpoint is loaded at configure")
    assert actors.change(PolicyParameters.defaults(checkpoint=str(actor_file), exploration="ou")) is None
    actors.use(actors.load())
    assert actors.actor.reloader.path == actor_file and actors.actor.exploration.kind == "ou"


def test_stale_input_goes_stale_and_back(actor_file, caplog):
    _, responder = _configured(actor_file, stale_after=1.0)
    caplog.set_level(logging.INFO)
    assert responder.check_stale(0.0) is None  # nothing came yet: not stale
    responder.respond(_observation([0.1, 0.2, 0.3]))
    arrived = responder.last_input_at
    assert responder.check_stale(arrived + 0.5) == pytest.approx(0.5) and not responder.stale
    responder.check_stale(arrived + 2.0)
    responder.check_stale(arrived + 3.0)
    assert responder.stale and responder.stale_episodes == 1  # one episode, however long
    responder.respond(_observation([0.1, 0.2, 0.3], step=1))
    responder.check_stale(responder.last_input_at)
    assert not responder.stale and responder.statistics()["stale_episodes"] == 1
    messages = [r.getMessage() for r in caplog.records]
    assert any(m.startswith("stale input: no observation for 2.0 s") for m in messages)
    assert "observations again: input no longer stale" in messages


def _as_trained_on(actor_file, tmp_path, env_id: str, task_digest: str = ""):
    """`actor_file` saved again as if trained on `env_id` (a task file's path) with `task_digest`."""
    actor, meta = load_policy(actor_file)
    path = tmp_path / "task_actor.safetensors"
    save_policy(path, actor, dataclasses.replace(meta, env_id=env_id, task_digest=task_digest))
    return path


def test_a_task_file_named_relative_is_the_env_the_actor_was_trained_on(actor_file, tmp_path, monkeypatch, caplog):
    monkeypatch.chdir(tmp_path)
    _, responder = _configured(_as_trained_on(actor_file, tmp_path, str(tmp_path / "task.yaml")))
    caplog.set_level(logging.WARNING)
    responder.respond(_observation([0.1, 0.2, 0.3], env_id="task.yaml"))
    assert not caplog.records
    responder.respond(_observation([0.1, 0.2, 0.3], env_id="elsewhere/task.yaml"))
    assert [r.getMessage() for r in caplog.records] == [
        f"observations come from 'elsewhere/task.yaml', the actor was trained on '{tmp_path / 'task.yaml'}'; "
        f"answering since the sizes match"]


def test_a_changed_task_is_one_warning_per_actor_however_often_it_reloads(actor_file, tmp_path, caplog):
    task = shutil.copytree(ROOT / "examples" / "cart_pole", tmp_path / "cart_pole") / "task.yaml"
    trained_on = "0" * 64  # a digest the task does not have: it changed since
    caplog.set_level(logging.WARNING)
    actors, _ = _configured(_as_trained_on(actor_file, tmp_path, str(task), trained_on))
    assert actors.reload()[0] and actors.reload()[0] and actors.policy_version == 3
    assert [r.getMessage() for r in caplog.records] == [
        f"{task} has changed since the actor was trained (task digest then {trained_on[:16]}, now "
        f"{current_digest(task)[:16]}): the model, task file or reward is not what it learnt"]


def test_an_action_the_actor_gives_as_nan_is_not_sent_and_counted(actor_file, tmp_path, caplog):
    path = nan_prone(actor_file, tmp_path / "nan_prone.safetensors")
    _, responder = _configured(path)
    caplog.set_level(logging.INFO)
    good, bad = np.array([0.0, 0.2, 0.3], np.float32), np.array([2.0, 0.2, 0.3], np.float32)
    np.testing.assert_allclose(_action(responder, _observation(good)), Policy.load(path)(good), atol=1e-6)
    assert responder.respond(_observation(bad, step=1)) is None
    assert responder.skipped == {NON_FINITE_ACTION: 1} and responder.not_answered == 1 and responder.answered == 1
    assert responder.statistics()["skipped"] == {NON_FINITE_ACTION: 1}
    (error,) = _errors(caplog)
    assert error.startswith(f"actor {path} gave the action [nan] in episode 0: nothing sent")


def test_an_actor_with_other_bounds_than_the_checkpoint_files_is_refused(actor_file, tmp_path):
    actors, responder = _configured(actor_file, actor_topic="/actors")  # Pendulum-v1: [-2, 2]
    wide = with_bounds(actor_file, tmp_path / "wide.safetensors", [-1e9], [1e9])
    assert not actors.take(policy_message(wide, 2))
    statistics = actors.statistics()
    assert statistics["actors_refused"] == 1 and statistics["policy_version"] == 1
    assert ("/actors version 2: new actor has action bounds low [-1e+09] high [1e+09]; the running one has "
            "low [-2] high [2]") in statistics["last_actor_error"]
    with_bounds(actor_file, actor_file, [-3.0], [3.0])  # the file itself, rewritten with other bounds
    ok, text = actors.reload()
    assert not ok and "new actor has action bounds low [-3] high [3]" in text
    obs = np.array([0.5, -0.5, 8.0], np.float32)
    reply = responder.respond(_observation(obs))
    assert reply.version == 1 and abs(float(reply.action[0])) <= 2.0
    np.testing.assert_allclose(reply.action, Policy.load(wide)(obs) / 5e8, atol=1e-6)  # the +-2 actor's


def test_without_a_checkpoint_the_bounds_are_the_action_space_of_the_env_made_here(actor_file, tmp_path, caplog):
    actors, responder = _core(PolicyParameters.defaults(actor_topic="/actors"))
    actors.use(actors.load())
    caplog.set_level(logging.INFO)
    wide = with_bounds(actor_file, tmp_path / "wide.safetensors", [-1e9], [1e9])
    assert not actors.take(policy_message(wide, 1)) and actors.actor is None  # the first actor is checked too
    assert actors.take(policy_message(actor_file, 1))
    obs = np.array([0.5, -0.5, 8.0], np.float32)
    np.testing.assert_allclose(responder.respond(_observation(obs)).action, Policy.load(actor_file)(obs), atol=1e-6)
    assert not actors.take(policy_message(wide, 2)) and actors.actor.version == 1
    # An actor in use whose bounds are not its env's (one put in use past the checks) is never
    # answered with.
    actors.use(dataclasses.replace(actors.actor, policy=Policy.load(wide), version=3, source="/actors version 3"))
    assert responder.respond(_observation(obs, step=1)) is None and responder.skipped == {ACTOR_BOUNDS: 1}
    assert (f"actor /actors version 3 not answered with: its action bounds are low [-1e+09] high [1e+09]; the local "
            f"ones, the action space of {ENV} made here, are low [-2] high [2]") in _errors(caplog)[-1]
    unknown = _as_trained_on(actor_file, tmp_path, "os:getcwd")  # gym.make would import `os` for it
    bounds = LocalBounds()
    assert not bounds.check(dataclasses.replace(actors.actor, policy=Policy.load(unknown)))
    assert bounds.scaler is None
    assert bounds.refusal == "no local action bounds for 'os:getcwd': 'os:getcwd' is no gymnasium env registered here"
