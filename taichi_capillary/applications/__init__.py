"""Applications of trained swarms: multi-source tasks, blocking and unblocking, leak rates
(docs/model.md#applications)."""
