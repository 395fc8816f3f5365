"""Common library: messages, transport, clock, geometry, data, metrics, model."""
