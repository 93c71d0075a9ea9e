"""Deployment of policies without learning, and its metrics (SPEC section 7)."""
