"""The wire contract: message validation and Zenoh key expressions."""
