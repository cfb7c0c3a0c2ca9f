"""Shared fixtures and settings: hypothesis is derandomised so CI is repeatable."""

from hypothesis import settings

settings.register_profile("ci", derandomize=True, deadline=None, max_examples=60)
settings.load_profile("ci")
