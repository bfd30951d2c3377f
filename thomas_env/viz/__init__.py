"""thomas_env/viz."""
