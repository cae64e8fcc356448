"""a new Ed25519 key pair for signed actors (--signing-key, policy_node trusted_keys)

`trainer keys --out DIR [--name NAME]` writes DIR/NAME.key, the private key the learner signs
each actor with (`trainer gym|bags --publish-actor TOPIC --signing-key DIR/NAME.key`; PKCS8 PEM,
mode 0600), and DIR/NAME.pub, the public key each robot's policy_node trusts
(`-p trusted_keys:="['DIR/NAME.pub']"`; SubjectPublicKeyInfo PEM). An existing key is never
overwritten: the robots trust the old one. The contract is in docs/fleet.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ddpg_ros.errors import OptionError
from ddpg_ros.signing import generate_keys, load_signing_key


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="the folder to write the pair into")
    parser.add_argument("--name", default="learner", help="the files' name: NAME.key and NAME.pub")


def main(args: argparse.Namespace) -> int:
    try:
        key_path, pub_path = generate_keys(args.out, args.name)
    except OSError as exc:  # a folder that cannot be made or written: the user's to fix, as a bad option is
        raise OptionError(f"--out {args.out}: cannot write a key there: {(exc.strerror or str(exc)).lower()}") from None
    key_id = load_signing_key(key_path).key_id
    print(f"wrote {key_path} (private, mode 0600: it stays with the learner) and {pub_path} (key id {key_id});\n"
          f"  sign: trainer gym|bags --publish-actor TOPIC --signing-key {key_path}\n"
          f"  trust: policy_node --ros-args -p actor_topic:=TOPIC -p trusted_keys:=\"['{pub_path}']\"")
    return 0
