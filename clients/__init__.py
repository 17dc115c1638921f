"""Clients of the service: the replay CLI, the path walker the load tools share, a local server
starter and sample images (the SDK is the separate distribution in clients/python)."""
