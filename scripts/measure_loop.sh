#!/usr/bin/env bash
# Measure the loop: a realtime run of sim_node + policy_node through the launcher, then the
# loop rate, deadline misses and round-trip latency from sim_node's statistics.
#   scripts/measure_loop.sh [CHECKPOINT] [STEPS] [RATE_HZ] [ENV_ID]
# Without a checkpoint it trains a throw-away HalfCheetah-v5 actor for 1200 steps (timing
# does not depend on how well the actor acts). Results land in runs/measure_loop/.
set -euo pipefail
cd "$(dirname "$0")/.."
source setup.bash
OUT=runs/measure_loop
mkdir -p "$OUT"
CKPT=${1:-}
STEPS=${2:-10000}
RATE=${3:-100.0}
ENV_ID=${4:-HalfCheetah-v5}
if [ -z "$CKPT" ]; then
    trainer gym --env "$ENV_ID" --steps 1200 --eval-every 1200 --eval-episodes 1 --out "$OUT/actor" \
        --overwrite --no-progress > "$OUT/trainer.log"
    CKPT=$OUT/actor/actor.safetensors
fi
# A domain of its own, localhost only: other loops on the machine do not interfere.
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-42} ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
launcher launch/loop.yaml \
    --set policy_node.checkpoint="$CKPT" --set policy_node.stats_file="$OUT/policy.json" \
    --set sim_node.env_id="$ENV_ID" --set sim_node.mode=realtime --set sim_node.rate_hz="$RATE" \
    --set sim_node.max_steps="$STEPS" --set sim_node.stats_file="$OUT/sim.json" > "$OUT/launcher.log" 2>&1
python - "$OUT" <<'PY'
import json, sys
out = sys.argv[1]
s = json.load(open(f"{out}/sim.json"))
p = json.load(open(f"{out}/policy.json"))
lat, comp, inf = s["latency_ms"], p["compute_us"], p["inference_us"]
print(f"{s['env_id']} realtime at {s['rate_hz']:.0f} Hz: {s['steps']} steps, achieved {s['achieved_rate_hz']:.2f} Hz, "
      f"deadline misses {s['deadline_misses']} ({100 * s['deadline_misses'] / s['ticks']:.2f}%), overruns {s['overruns']}")
print(f"round trip (ms): p50 {lat['p50']:.3f}  p99 {lat['p99']:.3f}  p99.9 {lat['p999']:.3f}  max {lat['max']:.3f}  (n={lat['count']})")
print(f"policy compute (us): p50 {comp['p50']:.1f} p99 {comp['p99']:.1f}; actor alone ({p['inference_backend']}): "
      f"p50 {inf['p50']:.1f} p99 {inf['p99']:.1f}")
print(f"rejected actions: {s['rejected']}")
PY
