"""Predictor: streams the reference horizon r(t..t+H) from observed human poses."""
