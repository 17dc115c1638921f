"""Clients of the service: the replay CLI (the SDK is the separate distribution in clients/python)."""
