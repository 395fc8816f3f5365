"""Common library: the bus, the node loop, messages, clock, geometry, data, metrics, model."""
