"""Contracts both sides import: messages and codec, topics, clock, config, errors.

Nothing in here does I/O or imports heavy dependencies, so every process (and
every pure core) can depend on it freely.
"""
