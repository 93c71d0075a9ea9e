"""Deployment of trained or heuristic policies without learning, and its metrics (SPEC section 7)."""
