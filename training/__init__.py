"""Training entry points: how the shipped models were made. Never imported by the runtime."""
