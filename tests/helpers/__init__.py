"""Fixtures and builders shared by test modules (never a test module of its own)."""
