# An actor for policy_node, as the trainer exported it (trainer --publish-actor TOPIC; policy_node
# -p actor_topic:=TOPIC). Published reliable, transient local, depth 1: a late joiner gets the newest.
std_msgs/Header header
uint64 version        # the exporting trainer's export count
string env_id
string sha256         # of data
uint8[] data          # the policy file's bytes, exactly what actor.safetensors holds
