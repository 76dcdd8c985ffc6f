"""What the service processes share: process life, Zenoh configuration, the
pose-worker pool, MCAP recording."""
