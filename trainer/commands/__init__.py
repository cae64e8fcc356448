"""The subcommands of `trainer`, one module each, as rosbag2's ros2bag/verb/: the module's
docstring (its first paragraph) is the command's help, `add_arguments(parser)` its options and
`main(args)` what it does; trainer/cli.py registers them. Options several commands share are in
`options.py`.

A command module imports at its top what parsing its arguments needs. The training loops, the
bag readers and ddpg_ros.perturbation it imports where it uses them: `trainer --help` builds
every command's parser, and would otherwise load matplotlib and mujoco on top of torch and
gymnasium for nothing.
"""
