"""thomas_env/data."""
