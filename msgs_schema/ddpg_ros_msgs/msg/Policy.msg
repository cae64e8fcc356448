# An actor for policy_node, as the trainer exported it (trainer --publish-actor TOPIC; policy_node
# -p actor_topic:=TOPIC). Published reliable, transient local, depth 1: a late joiner gets the newest.
std_msgs/Header header
uint64 version        # the exporting trainer's export count
string env_id
string sha256         # of data
uint8[] data          # the policy file's bytes, exactly what actor.safetensors holds
# Signed actors (docs/fleet.md, ddpg_ros/signing.py): "" and empty when unsigned.
string key_id         # the first 16 hex digits of sha256 of the signer's raw 32-byte Ed25519 public key
uint8[] signature     # Ed25519 over b"ddpg_ros-policy-v1\0" + key_id + b"\0" + version (8 bytes,
                      # big-endian) + env_id + b"\0" + bytes.fromhex(sha256)
