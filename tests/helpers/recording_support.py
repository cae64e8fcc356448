"""Helpers for the recorder and trainer-bags tests: a recorded real loop, and an independent
bag reader (the mcap library's own reader with mcap_ros2's decoder, not ours).

Each test takes its own ROS domain (the `ros` fixture's), with localhost-only discovery.
"""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass
from pathlib import Path

from helpers.ros_testing import NodeProcess, RosProcesses, make_checkpoint, read_json


def wait_for_log(node: NodeProcess, text: str, timeout: float, count: int = 1) -> None:
    end = time.monotonic() + timeout
    while node.log().count(text) < count:
        if node.proc.poll() is not None:
            raise AssertionError(f"{node.name} exited ({node.proc.returncode}) before logging {text!r}:\n"
                                 f"{node.log()[-3000:]}")
        if time.monotonic() > end:
            raise AssertionError(f"{node.name} did not log {text!r} in {timeout} s:\n{node.log()[-3000:]}")
        time.sleep(0.05)


@dataclass
class RecordedLoop:
    bag: Path
    sim: dict  # sim_node's stats_file
    policy: dict  # policy_node's stats_file
    recorder: dict  # the recorder's stats_file
    recorder_exit: int
    recorder_log: str


@dataclass
class LoopProcesses:
    """One loop's sim_node and policy_node, their logs and stats files in `folder`."""

    namespace: str | None
    folder: Path
    sim: NodeProcess
    policy: NodeProcess | None = None
    killed: bool = False

    def stats(self, node: str) -> dict:
        return read_json(self.folder / f"{node}{file_suffix(self.namespace)}.json")

    def kill(self) -> None:
        """SIGKILL both, as a robot that loses power: nothing is closed or flushed."""
        self.killed = True
        for node in (self.sim, self.policy):
            node.proc.send_signal(signal.SIGKILL)
            assert node.wait(10) == -signal.SIGKILL, node.log()


def file_suffix(namespace: str | None) -> str:
    """A loop's own file names: sim.json, or sim_robot1.json in /robot1."""
    return (namespace or "").replace("/", "_")


@dataclass
class Recording:
    """Loops and one recorder, running (start_recording) until stop_recording."""

    bag: Path
    folder: Path
    loops: list[LoopProcesses]
    recorder: NodeProcess


def start_recording(ros: RosProcesses, tmp: Path, namespaces: list[str | None], seeds: list[int], steps: list[int], *,
                    env_id: str = "Pendulum-v1", max_episode_steps: int = 100, exploration: str = "none",
                    sigma: float = 0.1, extra_topics: list[str] | None = None, recorder_params: dict | None = None,
                    checkpoint: Path | None = None, sim_params: dict | None = None) -> Recording:
    """Per namespace a sim_node (lockstep, its `steps` steps, its seed, and `sim_params`) and a
    policy_node (its seed), and one recorder, as real processes (from the `ros` fixture, which
    stops them), their
    logs and files in `tmp`. With namespaces:=[...] in `recorder_params` the recorder runs in
    the root namespace and records those loops; without, it runs in the first loop's namespace
    and records that loop by its relative names, as a lone loop's recorder does.

    Start order makes the count exact: the sims first (each waits for a policy), then the
    recorder, which must have matched every sim's publishers before the policies start and
    the sims with them.
    """
    bag = tmp / "bag"
    loops = []
    for namespace, seed, loop_steps in zip(namespaces, seeds, steps, strict=True):
        loops.append(LoopProcesses(namespace, tmp, ros.node("sim_node", {
            "env_id": env_id, "mode": "lockstep", "max_steps": loop_steps, "max_episode_steps": max_episode_steps,
            "seed": seed, "action_timeout": 1.0, "stats_file": str(tmp / f"sim{file_suffix(namespace)}.json"),
            "wait_for_recorder": True, **(sim_params or {})}, namespace=namespace, folder=tmp)))
    params = recorder_params or {}
    recorder_namespace = None if "namespaces" in params else namespaces[0]
    recorder = ros.node("recorder", {
        "output": str(bag), "stats_file": str(tmp / "recorder.json"),
        **({"topics": extra_topics} if extra_topics else {}), **params}, namespace=recorder_namespace, folder=tmp)
    for loop in loops:
        wait_for_log(recorder, f"{loop.namespace or ''}/observation: publisher matched", 60)
    for topic in extra_topics or []:
        wait_for_log(recorder, f"{topic}: publisher matched", 60)
    for loop, seed in zip(loops, seeds):
        suffix = file_suffix(loop.namespace)
        ckpt = checkpoint or make_checkpoint(tmp / f"actor{suffix}.safetensors", env_id, seed=seed)
        loop.policy = ros.node("policy_node", {
            "checkpoint": str(ckpt), "exploration": exploration, "exploration_sigma": sigma, "seed": seed,
            "stats_file": str(tmp / f"policy{suffix}.json")}, namespace=loop.namespace, folder=tmp)
    return Recording(bag, tmp, loops, recorder)


def stop_recording(recording: Recording, stop_signal: str = "SIGINT") -> tuple[int, str]:
    """Once each loop's sim (but a killed one's) has run its steps: its policy stopped, then
    the recorder by `stop_signal`; (the recorder's exit status, its log)."""
    alive = [loop for loop in recording.loops if not loop.killed]
    for loop in alive:
        assert loop.sim.wait(180) == 0, loop.sim.log()
    time.sleep(0.5)  # the last answers in flight
    for loop in alive:
        assert loop.policy.stop() == 0, loop.policy.log()
    recorder = recording.recorder
    if recorder.proc.poll() is None:
        recorder.proc.send_signal(getattr(signal, stop_signal))
    return recorder.wait(30), recorder.log()


def record_loop(ros: RosProcesses, tmp: Path, *, env_id: str = "Pendulum-v1", steps: int = 1000,
                max_episode_steps: int = 100, exploration: str = "none", sigma: float = 0.1,
                extra_topics: list[str] | None = None, recorder_params: dict | None = None,
                namespace: str | None = None, stop_signal: str = "SIGINT", checkpoint: Path | None = None,
                seed: int = 0, sim_params: dict | None = None) -> RecordedLoop:
    """One loop (start_recording) recorded from its first message to its last, by a recorder in
    the loop's namespace."""
    recording = start_recording(
        ros, tmp, [namespace], [seed], [steps], env_id=env_id, max_episode_steps=max_episode_steps,
        exploration=exploration, sigma=sigma, extra_topics=extra_topics, recorder_params=recorder_params,
        checkpoint=checkpoint, sim_params=sim_params)
    recorder_exit, recorder_log = stop_recording(recording, stop_signal)
    loop = recording.loops[0]
    return RecordedLoop(recording.bag, loop.stats("sim"), loop.stats("policy"), read_json(tmp / "recorder.json"),
                        recorder_exit, recorder_log)


def read_with_mcap(bag: Path) -> dict[str, list]:
    """Every message of a bag's .mcap files, decoded by mcap_ros2, per topic, in file order.

    Uses the mcap library's non-seeking reader, which reads record by record and needs no
    summary, so a file cut off by a crash reads up to the cut (what follows it is ignored).
    """
    from mcap.reader import NonSeekingReader
    from mcap_ros2.decoder import DecoderFactory

    messages: dict[str, list] = {}
    for path in sorted(Path(bag).glob("*.mcap"), key=lambda p: int(p.stem.rsplit("_", 1)[1])):
        with path.open("rb") as f:
            reader = NonSeekingReader(f, decoder_factories=[DecoderFactory()])
            try:
                # File order: in log-time order the reader would hold everything until the end,
                # and a truncated end would take it all.
                for _schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
                    messages.setdefault(channel.topic, []).append((message.log_time, decoded))
            except Exception as exc:  # the truncated end of a killed recording
                messages.setdefault("__errors__", []).append(f"{path.name}: {type(exc).__name__}: {exc}")
    return messages


def joinable_steps(messages: dict[str, list], namespace: str = "") -> list[tuple[int, int]]:
    """The (episode, step) keys the independent reader's messages join into, by the message
    contract: observation (e, t), not an episode end, with the action answering (e, t) and
    observation (e, t + 1), reached by that action and not by the sim's fallback."""
    seen = {(m.episode, m.step): m for _, m in messages.get(f"{namespace}/observation", [])}
    answered = {(m.episode, m.step) for _, m in messages.get(f"{namespace}/action", [])}
    return [key for key, m in seen.items() if not (m.terminated or m.truncated) and key in answered
            and (key[0], key[1] + 1) in seen and not seen[key[0], key[1] + 1].fallback_action]


def wait_for_files(bag: Path, count: int, timeout: float) -> None:
    """Until the recorder has started `count` .mcap files (split by duration): it has recorded
    for that many split periods, however fast this machine runs the loop."""
    end = time.monotonic() + timeout
    while len(list(Path(bag).glob("*.mcap"))) < count:
        if time.monotonic() > end:
            raise AssertionError(f"{bag} has fewer than {count} .mcap files after {timeout} s")
        time.sleep(0.1)
