"""Shared test helpers (model checkpoints built offline); import from tests.helpers.models."""
