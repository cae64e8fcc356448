"""policy_node: answers each Observation with the trained actor's Action."""
