"""thomas_env/metrics."""
