"""thomas_env/commands."""
