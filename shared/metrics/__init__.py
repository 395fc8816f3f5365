"""Scoring: nuScenes detection metrics, trajectory metrics."""
