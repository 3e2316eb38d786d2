"""Shipped scenario presets (YAML data, validated by server.schema)."""
