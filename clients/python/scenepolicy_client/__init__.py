"""Python client SDK for the scenepolicy service."""
