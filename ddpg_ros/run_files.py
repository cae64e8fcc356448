"""The files of a training run folder (`trainer ... --out DIR`).

The trainer writes them; policy_node loads POLICY_FILE, `--resume` reads TRAINING_FILE, and
the demo and the latency tool find them by these names.
"""

POLICY_FILE = "actor.safetensors"        # the actor and what policy_node needs to run it
TRAINING_FILE = "checkpoint.safetensors"  # every network and optimiser state, for --resume
CURVE_CSV = "learning_curve.csv"          # one row per noise-free evaluation
CURVE_PNG = "learning_curve.png"
STATS_CSV = "train_stats.csv"             # `trainer bags`: losses and mean Q every --log-every updates
BEST_FILE = "best_actor.safetensors"      # the actor of the best noise-free evaluation so far
SUMMARY_JSON = "summary.json"             # what the run was and how it went (`trainer compare` reads it)
VIDEOS_DIR = "videos"                     # `--video`: a clip of each new best, the demo's final actor
FINAL_CLIP = "final.mp4"                  # the demo's: its final actor's first episode


def eval_clip(at: int) -> str:
    """The clip of the evaluation at env step or update `at` that set a new best."""
    return f"eval-{at}.mp4"
