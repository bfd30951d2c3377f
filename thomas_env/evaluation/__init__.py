"""thomas_env/evaluation."""
