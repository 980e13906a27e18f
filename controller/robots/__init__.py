"""Shipped robot config files (TOML)."""
