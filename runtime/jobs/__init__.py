"""Deliveries and what survives a restart: the job runner, its store and the crash-safe state file."""
