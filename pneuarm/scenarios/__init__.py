"""Scenarios: named run configurations (``scenarios/*.toml``) and their runner."""
