"""Helpers for the ROS tests: real node processes, and an rclpy probe in the test process.

Every test that starts nodes takes its own ROS_DOMAIN_ID and localhost-only discovery, so
tests running side by side (and other sessions on the machine) never see each other. Tests
take their nodes, probes and other programs from the `ros` fixture (RosProcesses), which
stops them at the test's end.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO

import numpy as np

from ddpg_ros.ros.launch_description import parameter_arguments

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def _domain_block() -> range:
    """This pytest process's share of the domains 1..101 (Linux's safe range): all of them, or
    under pytest-xdist worker k of N's 101 // N, so that two workers never share a domain."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    worker = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw"))
    size = 101 // workers
    return range(1 + worker * size, 1 + (worker + 1) * size)


# Every test that starts nodes takes the next domain of its process's block, the start spread
# by pid so that two pytest runs at once rarely share one.
_block = _domain_block()
_domains = itertools.count(os.getpid() % len(_block))


def new_domain() -> int:
    return _block[next(_domains) % len(_block)]


def ros_env(domain: int) -> dict:
    return {**os.environ, "ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
            "PYTHONUNBUFFERED": "1", "PYTHONFAULTHANDLER": "1"}  # a crash leaves its traceback in the log


class NodeProcess:
    """One node executable as a user starts it: `EXE --ros-args -p k:=v -r __ns:=NS`."""

    def __init__(self, exe: str, domain: int, tmp: Path, params: dict | None = None,
                 namespace: str | None = None, executable_path: str | None = None):
        self.name = exe + (namespace or "").replace("/", "_")
        self.log_path = tmp / f"{self.name}.log"
        n = 1
        while self.log_path.exists():
            n += 1
            self.log_path = tmp / f"{self.name}.{n}.log"
        cmd = [executable_path or str(BIN / exe), "--ros-args", *parameter_arguments(params or {})]
        if namespace:
            cmd += ["-r", f"__ns:={namespace}"]
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(cmd, env=ros_env(domain), stdout=self._log, stderr=subprocess.STDOUT,
                                     cwd=tmp)

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text()

    def wait(self, timeout: float) -> int:
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.stop()
            raise AssertionError(f"{self.name} did not finish in {timeout} s:\n{self.log()[-3000:]}")

    def stop(self, timeout: float = 15.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode


def read_json(path: Path) -> dict:
    return json.loads(Path(path).read_text())


def make_checkpoint(path: Path, env_id: str, seed: int = 0, last_action_in_observation: bool = False) -> Path:
    """An untrained actor for `env_id`, saved as policy_node loads it (taking its last action
    after the observation where asked)."""
    import gymnasium as gym
    import torch

    from ddpg_ros.ddpg.checkpoint import PolicyMeta, save_policy
    from ddpg_ros.ddpg.config import make_config
    from ddpg_ros.ddpg.networks import Actor
    from ddpg_ros.envs import make_env

    env = make_env(env_id) if env_id.endswith(".yaml") else gym.make(env_id)  # a task file, or a gymnasium id
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    low, high = env.action_space.low.tolist(), env.action_space.high.tolist()
    env.close()
    cfg = make_config("modern", last_action_in_observation=last_action_in_observation)
    torch.manual_seed(seed)
    actor = Actor(obs_dim + (act_dim if last_action_in_observation else 0), act_dim, cfg.network)
    save_policy(path, actor, PolicyMeta(env_id, obs_dim, act_dim, low, high, cfg, step=seed))
    return path


def replay_physics(env_id: str, actions: list, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The observations and rewards the env gives from reset(seed) for `actions`, None
    repeating the last applied one (sim_node's hold fallback; zero before the first): the
    physics sim_node must have run, to compare its published observations with."""
    import gymnasium as gym

    env = gym.make(env_id)
    obs, _ = env.reset(seed=seed)
    observations, rewards = [obs], [0.0]
    applied = np.zeros(env.action_space.shape, dtype=np.float64)
    for action in actions:
        applied = applied if action is None else np.asarray(action, dtype=np.float64)
        obs, reward, *_ = env.step(applied)
        observations.append(obs)
        rewards.append(reward)
    env.close()
    return np.array(observations), np.array(rewards)


def live_and_in_process_grids(trainer, actor: Path, out: Path, *grid_args: str) -> tuple[dict, dict]:
    """`trainer robustness ACTOR GRID_ARGS` run live (its node logs in out/logs) and in-process:
    the two JSON results."""
    grids = {}
    for mode, extra in (("live", ["--live", str(out / "logs")]), ("in-process", [])):
        result = trainer("robustness", str(actor), *grid_args, "--json", str(out / f"{mode}.json"),
                         "--plot", str(out / f"{mode}.png"), "--no-progress", *extra)
        assert result.returncode == 0, result.stderr
        grids[mode] = json.loads((out / f"{mode}.json").read_text())
    return grids["live"], grids["in-process"]


def assert_replayed(env_id: str, observations: list, applied: list) -> np.ndarray:
    """The published `observations` (messages with .observation, from reset on) must be the
    replayed physics of `applied` (replay_physics) to float32 precision; the replay's rewards."""
    expected, rewards = replay_physics(env_id, applied)
    worst = np.abs(np.array([m.observation for m in observations]) - expected).max(axis=1)
    off = np.flatnonzero(worst >= 1e-4)
    assert not len(off), (f"observations differ from the replay from step {off[0]} on, by up to {worst.max():.3g} "
                          f"(per step: {np.round(worst[:20], 5).tolist()})")
    return rewards


class Probe:
    """An rclpy node inside the test, on its own context and domain."""

    def __init__(self, domain: int, namespace: str = "", name: str = "probe"):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node(name, namespace=namespace or None, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._clients: dict = {}

    def record(self, msg_type, topic: str) -> list:
        from ddpg_ros.ros import loop_qos

        got: list = []
        self.node.create_subscription(msg_type, topic, lambda m: got.append((time.monotonic(), m)),
                                      loop_qos.RECORDER_SUBSCRIBER)
        return got

    def subscribe(self, msg_type, topic: str, callback):
        from ddpg_ros.ros import loop_qos

        return self.node.create_subscription(msg_type, topic, callback, loop_qos.RECORDER_SUBSCRIBER)

    def publisher(self, msg_type, topic: str):
        from ddpg_ros.ros import loop_qos

        return self.node.create_publisher(msg_type, topic, loop_qos.STREAM_PUBLISHER)

    def matched_publishers(self, topic: str) -> int:
        """Publishers matched with this probe's subscription to `topic`: their messages reach it
        from now on (the graph's count_publishers can show a publisher before that)."""
        name = self.node.resolve_topic_name(topic)
        return sum(s.get_publisher_count() for s in self.node.subscriptions if s.topic_name == name)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def spin_until(self, predicate, timeout: float, message: str = "condition") -> None:
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > end:
                raise AssertionError(f"timed out after {timeout} s waiting for {message}")
            self.executor.spin_once(timeout_sec=0.05)

    def client(self, srv_type, name: str, timeout: float = 30.0):
        """This probe's one client of the service `name`, ready to call."""
        if name not in self._clients:
            client = self.node.create_client(srv_type, name)
            self.spin_until(lambda: client.service_is_ready(), timeout, f"service {name}")
            # Ready means the request path is matched; the server gives its answer 100 ms to find
            # our reader, then drops it (ros2/ros2#1253, "failed to send response (timeout)"). A
            # Trigger cannot be sent twice to find out, so discovery gets half a second to finish first.
            self.spin_for(0.5)
            self._clients[name] = client
        return self._clients[name]

    def call(self, srv_type, name: str, timeout: float = 10.0, request=None):
        """`request` (default: an empty one) to the service `name`; its answer."""
        future = self.client(srv_type, name, timeout).call_async(request or srv_type.Request())
        self.spin_until(future.done, timeout, f"answer of {name}")
        return future.result()

    def close(self) -> None:
        if not self.context.ok():  # closed already: by the test, before the fixture's teardown
            return
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


class Parameters:
    """rclpy's parameter client on a probe: the services `ros2 param set/get` call."""

    def __init__(self, probe: Probe, node_name: str):
        from rclpy.parameter_client import AsyncParameterClient

        self.probe = probe
        self.client = AsyncParameterClient(probe.node, node_name)
        probe.spin_until(lambda: self.client.services_are_ready(), 60, f"parameter services of {node_name}")
        # "Ready" means our requests reach the node, not that its answers reach us yet: the server
        # gives an answer 100 ms to find our reader, then drops it (ros2/ros2#1253, "failed to
        # send response (timeout)"), which can lose the first set of a node just started. An
        # empty get and set change nothing; sent until each is answered, both paths are known.
        for call in (self.client.get_parameters, self.client.set_parameters):
            probe.spin_until(lambda call=call: self._answered(call([]), 2.0), 60, f"{node_name}'s first answer")

    def _answered(self, future, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not future.done() and time.monotonic() < end:
            self.probe.executor.spin_once(timeout_sec=0.05)
        return future.done()

    def _wait(self, future):
        self.probe.spin_until(future.done, 10, "a parameter service answer")
        return future.result()

    def set(self, **values):
        """The SetParametersResult of each value, set one by one as `ros2 param set` does."""
        from rclpy.parameter import Parameter

        return self._wait(self.client.set_parameters([Parameter(k, value=v) for k, v in values.items()])).results

    def get(self, *names):
        from rclpy.parameter import parameter_value_to_python

        return [parameter_value_to_python(v) for v in self._wait(self.client.get_parameters(list(names))).values]


class Lifecycle:
    """A managed node's lifecycle services, as `ros2 lifecycle get/set` calls them."""

    def __init__(self, probe: Probe, node: str):
        self.probe, self.node = probe, node

    def state(self) -> str:
        from lifecycle_msgs.srv import GetState

        return self.probe.call(GetState, f"{self.node}/get_state").current_state.label

    def change(self, transition_id: int) -> bool:
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        request = ChangeState.Request(transition=Transition(id=transition_id))
        return self.probe.call(ChangeState, f"{self.node}/change_state", request=request).success


def _stop(proc: subprocess.Popen, grace_s: float = 30.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class RosProcesses:
    """The node processes, probes and other programs one test starts, on the test's own domain
    and in its tmp folder; the `ros` fixture (conftest.py) stops them all at the test's end.

        sim = ros.node("sim_node", {"max_steps": 50, "stats_file": str(tmp_path / "sim.json")})
        probe = ros.probe()
        ...
        assert sim.stop() == 0, sim.log()   # where the test checks what a stop leaves behind

    A test that asserts on an exit code or on the files a node writes at close stops the node
    itself, as above; the teardown then finds it stopped.
    """

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.domain = new_domain()
        self._started: list[NodeProcess | Probe | tuple[subprocess.Popen, IO | None]] = []

    def node(self, exe: str, params: dict | None = None, namespace: str | None = None,
             executable_path: str | None = None, domain: int | None = None, folder: Path | None = None) -> NodeProcess:
        """`exe` started as a user starts it (NodeProcess), on the test's domain unless given
        another (new_domain(), for a second loop kept apart), run in and logging to the tmp
        folder unless given another."""
        node = NodeProcess(exe, self.domain if domain is None else domain, folder or self.tmp, params, namespace,
                           executable_path)
        self._started.append(node)
        return node

    def probe(self, namespace: str = "", name: str = "probe", domain: int | None = None) -> Probe:
        probe = Probe(self.domain if domain is None else domain, namespace, name)
        self._started.append(probe)
        return probe

    def process(self, cmd: list[str], log_path: Path | None, **popen_args) -> subprocess.Popen:
        """A program started other than as NodeProcess starts a node (the trainer, a bag writer,
        a launcher, a node in another environment), its output in `log_path` (None: where
        `popen_args` say); stopped at the end if it still runs (SIGINT, killed after 30 s: a
        launcher stops its nodes, a trainer saves)."""
        log = open(log_path, "w") if log_path else None
        if log:
            popen_args = {"stdout": log, "stderr": subprocess.STDOUT, **popen_args}
        proc = subprocess.Popen(cmd, **popen_args)
        self._started.append((proc, log))
        return proc

    def close(self, show_logs: bool) -> None:
        """Probes closed, nodes stopped (SIGINT, killed after 15 s) and other programs killed,
        the last started first; with `show_logs` (the test failed), each node's log tail is
        printed for the report."""
        errors = []
        for started in reversed(self._started):
            try:
                if isinstance(started, Probe):
                    started.close()
                elif isinstance(started, NodeProcess):
                    started.stop()
                else:
                    proc, log = started
                    _stop(proc)
                    if log:
                        log.close()
            except Exception as exc:  # stop the rest all the same
                errors.append(exc)
        if show_logs:
            for node in self._started:
                if isinstance(node, NodeProcess):
                    print(f"----- {node.log_path.name} (exit code {node.proc.returncode}) -----\n{node.log()[-3000:]}")
        if errors:
            raise errors[0]
