"""Recorder stress: does the recorder lose anything at 2 x 1 kHz?

Three real processes on their own ROS domain (localhost discovery only):
  a publisher  (this script with --publisher): `observation` (ddpg_ros_msgs/Observation, 17
               floats) and `action` (Action, 6 floats), each at --rate Hz for --seconds, with
               the loop's publisher QoS; every message carries its sequence number in `step`;
  the recorder (the `recorder` executable, as a user starts it);
  this script, which waits for the publisher, stops the recorder with SIGINT and then
  counts the messages in the bag with the mcap library's own reader and decodes every
  one with mcap_ros2's decoder: lost = published - recorded, plus gaps and duplicates.

    .venv/bin/python benchmarks/recorder_stress.py [--rate 1000] [--seconds 30] [--domain 97]
        [--compression zstd] [--max-file-size 0] [--keep DIR]

Exit status 1 when a message was lost or duplicated.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BIN = Path(sys.executable).parent


def ros_env(domain: int) -> dict:
    return {**os.environ, "ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
            "PYTHONUNBUFFERED": "1"}


def publisher(rate: float, seconds: float, subscribers: int, report: Path) -> int:
    """Publish both topics at `rate` until `seconds` have passed; catch up on late ticks."""
    import array

    import rclpy
    from ddpg_ros_msgs.msg import Action, Observation

    from ddpg_ros.ros import names, loop_qos

    rclpy.init()
    node = rclpy.create_node("stress_publisher")
    obs_pub = node.create_publisher(Observation, names.OBSERVATION, loop_qos.STREAM_PUBLISHER)
    act_pub = node.create_publisher(Action, names.ACTION, loop_qos.STREAM_PUBLISHER)
    end = time.monotonic() + 30
    while obs_pub.get_subscription_count() < subscribers or act_pub.get_subscription_count() < subscribers:
        if time.monotonic() > end:
            print("publisher: no recorder subscribed in 30 s", file=sys.stderr)
            return 1
        time.sleep(0.05)
    time.sleep(0.5)  # graph entries can show up a little before the data path is matched
    obs, act = Observation(), Action()
    obs.header.frame_id = act.header.frame_id = "Stress-v0"
    obs.observation = array.array("f", [0.5] * 17)
    act.action = array.array("f", [0.25] * 6)
    period = 1.0 / rate
    n = int(round(rate * seconds))
    late = 0
    start = time.monotonic()
    for i in range(n):
        due = start + i * period
        now = time.monotonic()
        if now < due:
            time.sleep(due - now)
        elif now - due > period:
            late += 1
        stamp = node.get_clock().now().to_msg()
        obs.header.stamp = act.header.stamp = stamp
        obs.step = act.step = i
        obs.episode = act.episode = 0
        obs_pub.publish(obs)
        act_pub.publish(act)
    elapsed = time.monotonic() - start
    time.sleep(0.5)  # let reliable retransmissions finish before the writers go away
    report.write_text(json.dumps({"published": n, "elapsed_s": elapsed, "rate_hz": n / elapsed,
                                  "late_ticks": late}))
    node.destroy_node()
    rclpy.shutdown()
    return 0


def cpu_seconds(pid: int) -> float:
    """user + system CPU seconds of a running process, from /proc (nan where there is none)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def count_bag(bag: Path) -> dict:
    """Per topic: messages and sequence numbers, read with mcap's reader and mcap_ros2's decoder."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    steps: dict[str, list[int]] = {}
    for path in sorted(bag.glob("*.mcap")):
        with path.open("rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _schema, channel, _message, decoded in reader.iter_decoded_messages():
                steps.setdefault(channel.topic, []).append(int(decoded.step))
    return steps


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rate", type=float, default=1000.0, help="messages per second on each topic")
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--domain", type=int, default=97, help="ROS_DOMAIN_ID for the three processes")
    parser.add_argument("--compression", default="zstd", choices=("zstd", "lz4", "none"))
    parser.add_argument("--max-file-size", type=int, default=0, help="recorder split size in bytes (0: none)")
    parser.add_argument("--keep", type=Path, help="keep the bag here instead of a temporary folder")
    parser.add_argument("--publisher", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--report", type=Path, help=argparse.SUPPRESS)
    return parser.parse_args(argv)


def record_the_publisher(args: argparse.Namespace, tmp: Path, bag: Path) -> tuple[bool, int, float]:
    """The recorder started, the publisher run to its end, the recorder stopped with SIGINT:
    whether the publisher succeeded, the recorder's exit code and its CPU seconds."""
    env = ros_env(args.domain)
    rec_log = open(tmp / "recorder.log", "w")
    recorder = subprocess.Popen(
        [str(BIN / "recorder"), "--ros-args", "-p", f"output:={bag}", "-p", f"compression:={args.compression}",
         "-p", f"max_file_size:={args.max_file_size}", "-p", f"stats_file:={tmp / 'recorder.json'}"],
        env=env, stdout=rec_log, stderr=subprocess.STDOUT)
    try:
        pub = subprocess.run(
            [sys.executable, __file__, "--publisher", "--rate", str(args.rate), "--seconds", str(args.seconds),
             "--report", str(tmp / "publisher.json")], env=env, timeout=args.seconds + 120)
        if pub.returncode != 0:
            print(f"publisher failed ({pub.returncode}); recorder log:\n{(tmp / 'recorder.log').read_text()}")
        else:
            time.sleep(0.5)
    finally:
        recorder_cpu = cpu_seconds(recorder.pid)
        recorder.send_signal(signal.SIGINT)
        recorder.wait(30)
        rec_log.close()
    return pub.returncode == 0, recorder.returncode, recorder_cpu


def report(args: argparse.Namespace, bag: Path, published: dict, recorder_exit: int, recorder_cpu: float) -> bool:
    """Print what was published, recorded, lost and duplicated; True when nothing was lost."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    steps = count_bag(bag)
    read_s = time.perf_counter() - t0
    size = sum(p.stat().st_size for p in bag.glob("*.mcap"))
    n = published["published"]
    print(f"publisher: {n} messages on each of 2 topics in {published['elapsed_s']:.2f} s "
          f"({published['rate_hz']:.1f} Hz per topic, {published['late_ticks']} ticks late by > 1 period)")
    print(f"recorder exit code {recorder_exit}; recorder CPU {recorder_cpu:.1f} s over the run "
          f"({100 * recorder_cpu / published['elapsed_s']:.0f}% of one core while publishing, start-up included); "
          f"publisher + recorder {usage.ru_utime + usage.ru_stime:.1f} s")
    ok = recorder_exit == 0
    for topic in ("/observation", "/action"):
        got = steps.get(topic, [])
        unique = set(got)
        lost = n - len(unique)
        dup = len(got) - len(unique)
        order = sum(1 for a, b in zip(got, got[1:]) if b < a)
        ok &= lost == 0 and dup == 0
        print(f"{topic:13s} published {n}, recorded {len(got)}, lost {lost}, duplicates {dup}, out of order {order}")
    print(f"bag: {len(list(bag.glob('*.mcap')))} .mcap files, {size / 1e6:.2f} MB ({args.compression}); "
          f"read back and decoded with mcap + mcap_ros2 in {read_s:.2f} s")
    print("PASS: nothing lost" if ok else "FAIL: messages lost or duplicated")
    return ok


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.publisher:
        return publisher(args.rate, args.seconds, 1, args.report)
    tmp = Path(tempfile.mkdtemp(prefix="recorder_stress_"))
    bag = (args.keep or tmp) / "stress_bag"
    if bag.exists():
        shutil.rmtree(bag)
    published_ok, recorder_exit, recorder_cpu = record_the_publisher(args, tmp, bag)
    if not published_ok:
        return 1
    ok = report(args, bag, json.loads((tmp / "publisher.json").read_text()), recorder_exit, recorder_cpu)
    if not args.keep:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
