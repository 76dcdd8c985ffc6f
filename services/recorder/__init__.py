"""Recorder: writes every key of a robot (state, human, horizon, command, events) to MCAP."""
