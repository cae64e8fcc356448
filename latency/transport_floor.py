"""The transport floor: a bare rclpy echo pair in two processes, nothing else on the path.

    python -m latency.transport_floor echo                 # answers each ping, until SIGINT
    python -m latency.transport_floor ping --rate 100 --steps 3000 --out floor.json

`ping` publishes an Observation-sized message at a fixed rate and waits for `echo` to send
it back as an Action-sized message that echoes its stamp and step: the same message types,
QoS and lean wait as the control loop (ddpg_ros.ros.lean), with no physics and no actor.
Its round trip is what the loop's latency is compared with (`latency` runs it in the same
run). A ping whose echo has not come back by the next ping is a lost echo, the floor's
equivalent of a deadline miss.
"""

from __future__ import annotations

import argparse
import array
import json
import sys
import time

import numpy as np
import rclpy
from ddpg_ros_msgs.msg import Action, Observation

from ddpg_ros.atomic import atomic_write_text
from ddpg_ros.ros import loop_qos
from ddpg_ros.ros.lean import GcControl, LeanWait
from ddpg_ros.ros.node_main import init_without_signal_handlers
from ddpg_ros.ros.scheduling import realtime_priority_from_env
from ddpg_ros.ros.stamps import time_msg

PING = "latency_floor/ping"
PONG = "latency_floor/pong"


def _matched(pub, sub, timeout: float, stop) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end and not stop:
        if pub.get_subscription_count() > 0 and sub.get_publisher_count() > 0:
            return True
        time.sleep(0.02)
    return False


def echo(args, stop) -> int:
    node = rclpy.create_node("latency_floor_echo")
    pub = node.create_publisher(Action, PONG, loop_qos.STREAM_PUBLISHER)
    act_dim = args.act_dim

    def on_ping(msg: Observation) -> None:
        out = Action()
        out.header = msg.header
        out.episode = msg.episode
        out.step = msg.step
        out.action = np.frombuffer(msg.observation, dtype=np.float32)[:act_dim].tolist()
        pub.publish(out)

    sub = node.create_subscription(Observation, PING, on_ping, loop_qos.CONTROL_SUBSCRIBER)
    lean = LeanWait(node.context, [sub])
    gc_control = GcControl()
    gc_control.start()
    try:
        while not stop:
            if lean.wait(0.05):
                gc_control.slack(time.monotonic())
    finally:
        gc_control.stop()
        node.destroy_node()
    return 0


class Pinger:
    """Publishes ping i at tick i and keeps the round trip of the echo that answers it."""

    def __init__(self, node, args):
        self.node, self.args = node, args
        self.pub = node.create_publisher(Observation, PING, loop_qos.STREAM_PUBLISHER)
        self.sub = node.create_subscription(Action, PONG, self._on_pong, loop_qos.CONTROL_SUBSCRIBER)
        self.samples = np.full(args.steps, np.nan)
        self.step, self.sent, self.late = -1, 0.0, 0

    def _on_pong(self, msg: Action) -> None:
        received = time.monotonic()
        if msg.step == self.step and np.isnan(self.samples[msg.step]):
            self.samples[msg.step] = received - self.sent
        else:
            self.late += 1

    def _answered(self) -> bool:
        return self.step >= 0 and not np.isnan(self.samples[self.step])

    def _wait_until(self, lean: LeanWait, end: float, gc_control: GcControl | None = None) -> None:
        now = time.monotonic()
        while now < end:
            lean.wait(end - now)
            if gc_control is not None and self._answered():
                gc_control.slack(now)
            now = time.monotonic()

    def run(self, stop) -> None:
        lean = LeanWait(self.node.context, [self.sub])
        self._wait_until(lean, time.monotonic() + 0.5)  # the echo may still be matching our writer
        period = 1.0 / self.args.rate
        msg = Observation()
        msg.header.frame_id = "latency_floor"
        payload = np.linspace(-1, 1, self.args.obs_dim, dtype=np.float32)
        gc_control = GcControl()
        gc_control.start()
        next_tick = time.monotonic()
        try:
            for i in range(self.args.steps):
                self._wait_until(lean, next_tick, gc_control)
                if stop:
                    break
                msg.header.stamp = time_msg(self.node.get_clock().now().nanoseconds)
                msg.step = i
                msg.observation = array.array("f", payload.tobytes())  # as the sim builds each one
                self.step, self.sent = i, time.monotonic()
                self.pub.publish(msg)
                next_tick += period
                if time.monotonic() > next_tick:  # behind: skip ahead, as the sim does
                    next_tick = time.monotonic()
            self._wait_until(lean, time.monotonic() + period)  # the last echo
        finally:
            gc_control.stop()

    def result(self) -> dict:
        received = self.samples[~np.isnan(self.samples)]
        return {"rate_hz": self.args.rate, "steps": self.args.steps, "received": int(len(received)),
                "lost": int(self.args.steps - len(received)), "late": self.late, "samples_s": received.tolist()}


def ping(args, stop) -> int:
    node = rclpy.create_node("latency_floor_ping")
    pinger = Pinger(node, args)
    if not _matched(pinger.pub, pinger.sub, args.match_timeout, stop):
        print(f"floor ping: no echo matched in {args.match_timeout} s", file=sys.stderr)
        return 1
    pinger.run(stop)
    atomic_write_text(args.out, json.dumps(pinger.result()))
    node.destroy_node()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m latency.transport_floor", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="role", required=True)
    e = sub.add_parser("echo")
    e.add_argument("--act-dim", type=int, default=6)
    p = sub.add_parser("ping")
    p.add_argument("--rate", type=float, default=100.0)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--obs-dim", type=int, default=17)
    p.add_argument("--out", required=True)
    p.add_argument("--match-timeout", type=float, default=60.0)
    args = parser.parse_args(argv)
    print(realtime_priority_from_env(), flush=True)
    stop = init_without_signal_handlers([])
    try:
        return echo(args, stop) if args.role == "echo" else ping(args, stop)
    finally:
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == "__main__":
    sys.exit(main())
