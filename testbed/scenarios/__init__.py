"""The paper's experiments as scenario files (TOML)."""
