"""Viz: a robot's run live in Foxglove (the Foxglove SDK's WebSocket server), subscribe-only."""
