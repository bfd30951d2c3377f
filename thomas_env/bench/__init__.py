"""thomas_env/bench."""
