"""Core types and rules every layer shares: physics, errors, results, captures, safe file writing, progress,
JAX configuration."""
