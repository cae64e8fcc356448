"""The base class of every error that is the user's to fix (no torch, no rclpy).

A bad env id, checkpoint, bag, launch description or parameter raises a subclass of
`UserInputError` whose message says what was rejected and why. The programs print that
message on one line and exit with status 2, never a traceback; anything else is a bug.
"""


class UserInputError(ValueError):
    """Input the user gave that cannot be used; the message says which and why."""


class ConfigError(UserInputError):
    """A parameter value a node, or a hyper-parameter an agent, cannot run with; the message
    says which and why."""


class OptionError(UserInputError):
    """A command-line option (or a combination of them) a command cannot run with."""
