"""Streaming evaluation: the durable run log, what-had-arrived matching, reports."""
