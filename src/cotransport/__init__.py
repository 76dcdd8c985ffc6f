"""cotransport: human-robot co-transportation with a Fetch, disturbance-aware MPC with pose
optimization (Mahmud et al.), as a library shared by the services."""

__version__ = "0.1.0"
