"""Recordings: every state, goal, human frame and event to MCAP (JSON-schema channels,
so Foxglove and the mcap tools open them), read back, and plotted as the paper's figures."""
