"""`latency`: the control loop's round trip on this machine, beside the transport floor.

cli           options, the run in order, the budget's exit status
measure       the floor's and the loop's child processes, and what they report
report        percentile summaries, the table, the histogram PNG, the budget check
transport_floor   a bare rclpy echo pair (`python -m latency.transport_floor`)

The loop part starts sim_node, policy_node and the recorder by their executable names and
reads what sim_node writes at exit (`stats_file`: deadline_misses, achieved_rate_hz, ...;
`latency_file`: every round trip as .npy), so the tool measures the same nodes users run.
"""
