"""Applications of trained swarms: multi-source tasks, blocking and unblocking, leak rates
(SPEC section 8)."""
