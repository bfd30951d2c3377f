"""thomas_env/testing."""
