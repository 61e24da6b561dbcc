"""Subcommand groups of the `companion` CLI; each module exposes ``register(app)``."""
