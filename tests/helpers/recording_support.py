"""Helpers for the recorder and trainer-bags tests: a recorded real loop, and an independent
bag reader (the mcap library's own reader with mcap_ros2's decoder, not ours).

Each test takes its own ROS domain (the `ros` fixture's), with localhost-only discovery.
"""

from __future__ import annotations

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


def record_loop(ros: RosProcesses, tmp: Path, *, env_id: str = "Pendulum-v1", steps: int = 1000,
                max_episode_steps: int = 100, exploration: str = "none", sigma: float = 0.1,
                extra_topics: list[str] | None = None, recorder_params: dict | None = None,
                namespace: str | None = None, stop_signal: str = "SIGINT", checkpoint: Path | None = None,
                seed: int = 0) -> RecordedLoop:
    """sim_node (lockstep, `steps` steps), policy_node and the recorder as real processes
    (from the `ros` fixture, which stops them), their logs and files in `tmp`.

    Start order makes the count exact: the sim first (it waits for a policy), then the
    recorder, which must have matched the sim's publishers before the policy starts and
    the sim with it.
    """
    import signal

    bag = tmp / "bag"
    ckpt = checkpoint or make_checkpoint(tmp / "actor.safetensors", env_id, seed=seed)
    sim = ros.node("sim_node", {
        "env_id": env_id, "mode": "lockstep", "max_steps": steps, "max_episode_steps": max_episode_steps,
        "seed": seed, "action_timeout": 1.0, "stats_file": str(tmp / "sim.json"), "wait_for_recorder": True},
        namespace=namespace, folder=tmp)
    recorder = ros.node("recorder", {
        "output": str(bag), "stats_file": str(tmp / "recorder.json"),
        **({"topics": extra_topics} if extra_topics else {}), **(recorder_params or {})}, namespace=namespace,
        folder=tmp)
    wait_for_log(recorder, "observation: publisher matched", 60)
    for topic in extra_topics or []:
        wait_for_log(recorder, f"{topic}: publisher matched", 60)
    policy = ros.node("policy_node", {
        "checkpoint": str(ckpt), "exploration": exploration, "exploration_sigma": sigma, "seed": seed,
        "stats_file": str(tmp / "policy.json")}, namespace=namespace, folder=tmp)
    assert sim.wait(180) == 0, sim.log()
    time.sleep(0.5)  # the last answers in flight
    assert policy.stop() == 0, policy.log()
    if recorder.proc.poll() is None:
        recorder.proc.send_signal(getattr(signal, stop_signal))
    recorder_exit = recorder.wait(30)
    return RecordedLoop(bag, read_json(tmp / "sim.json"), read_json(tmp / "policy.json"),
                        read_json(tmp / "recorder.json"), recorder_exit, recorder.log())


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
