"""thomas_env/env."""
