"""Why an input is not acted on, as counted per reason and shown on /diagnostics."""

WRONG_SIZE = "wrong_size"
NON_FINITE = "non_finite"
TOO_OLD = "too_old"
TERMINAL = "terminal"  # nothing to act on: the sim resets next (not an error)
MISSING_JOINT = "missing_joint"  # a joint the interface names is not in the JointState
NO_INPUT_YET = "no_input_yet"    # an input topic has sent nothing yet
