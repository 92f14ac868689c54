"""Scenario schema: YAML settings validated into frozen dataclasses."""
