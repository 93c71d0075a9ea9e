"""Deployment of policies without learning, and its metrics (docs/model.md#deployment)."""
