"""`make demo` (`python -m demo`): the whole closed loop, learning while it runs."""
