"""Fetch bridge tests against Debian's rosmaster and a fake Fetch node."""
