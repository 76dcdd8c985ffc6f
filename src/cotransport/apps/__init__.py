"""The applications: the ``cotransport`` command, the Table I sweep and its report,
benchmarks, the embedded stack, the router and the container entrypoint."""
