"""Service tests against a real local stack (router, sim, predictor, pose workers)."""
