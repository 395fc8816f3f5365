"""The LASP model (placeholder docstring, completed below)."""
