"""Latency compensation: answer "the boxes at query time t" from older detections."""
