"""The services of cotransport, installed as ``cotransport.services``: thin Zenoh shells
around the library (parse config, open a session, validate what arrives, call, publish)."""
