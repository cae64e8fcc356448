"""The transport floor: a bare rclpy echo pair in two processes, nothing else on the path.

    python -m ddpg_ros.ros.floor echo                       # answers each ping, until SIGINT
    python -m ddpg_ros.ros.floor ping --rate 100 --steps 3000 --out floor.json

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
import os
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from ddpg_ros_msgs.msg import Action, Observation

from ddpg_ros.ros import qos
from ddpg_ros.ros.lean import GcControl, LeanWait, realtime_priority_from_env
from ddpg_ros.ros.node_main import init_without_signal_handlers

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
    pub = node.create_publisher(Action, PONG, qos.STREAM_PUBLISHER)
    act_dim = args.act_dim

    def on_ping(msg: Observation) -> None:
        out = Action()
        out.header = msg.header
        out.episode = msg.episode
        out.step = msg.step
        out.action = np.frombuffer(msg.observation, dtype=np.float32)[:act_dim].tolist()
        pub.publish(out)

    sub = node.create_subscription(Observation, PING, on_ping, qos.CONTROL_SUBSCRIBER)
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


def ping(args, stop) -> int:
    node = rclpy.create_node("latency_floor_ping")
    pub = node.create_publisher(Observation, PING, qos.STREAM_PUBLISHER)
    period = 1.0 / args.rate
    samples = np.full(args.steps, np.nan)
    state = {"step": -1, "sent": 0.0}
    late = [0]

    def on_pong(msg: Action) -> None:
        received = time.monotonic()
        if msg.step == state["step"] and np.isnan(samples[msg.step]):
            samples[msg.step] = received - state["sent"]
        else:
            late[0] += 1

    sub = node.create_subscription(Action, PONG, on_pong, qos.CONTROL_SUBSCRIBER)
    if not _matched(pub, sub, args.match_timeout, stop):
        print(f"floor ping: no echo matched in {args.match_timeout} s", file=sys.stderr)
        return 1
    lean = LeanWait(node.context, [sub])
    end = time.monotonic() + 0.5  # the echo may still be matching our writer
    while time.monotonic() < end:
        lean.wait(end - time.monotonic())

    msg = Observation()
    msg.header.frame_id = "latency_floor"
    payload = np.linspace(-1, 1, args.obs_dim, dtype=np.float32)
    gc_control = GcControl()
    gc_control.start()
    next_tick = time.monotonic()
    try:
        for i in range(args.steps):
            now = time.monotonic()
            while now < next_tick:
                lean.wait(next_tick - now)
                if state["step"] >= 0 and not np.isnan(samples[state["step"]]):
                    gc_control.slack(now)
                now = time.monotonic()
            if stop:
                break
            stamp = node.get_clock().now().nanoseconds
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
            msg.step = i
            msg.observation = array.array("f", payload.tobytes())
            state["step"] = i
            state["sent"] = time.monotonic()
            pub.publish(msg)
            next_tick += period
            if time.monotonic() > next_tick:  # behind: skip ahead, as the sim does
                next_tick = time.monotonic()
        end = time.monotonic() + period
        while time.monotonic() < end:  # the last echo
            lean.wait(end - time.monotonic())
    finally:
        gc_control.stop()
    received = samples[~np.isnan(samples)]
    result = {"rate_hz": args.rate, "steps": args.steps, "received": int(len(received)),
              "lost": int(args.steps - len(received)), "late": late[0], "samples_s": received.tolist()}
    path = Path(args.out)
    tmp = path.with_suffix(path.suffix + f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(result))
    os.replace(tmp, path)
    node.destroy_node()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ddpg_ros.ros.floor", description=__doc__.split("\n\n")[0])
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
