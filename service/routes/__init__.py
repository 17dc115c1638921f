"""The HTTP API's routers, one module per resource: ``nodes`` (frames of new nodes and their
views), ``maps`` (a robot's map and session), ``labels``, ``health`` (liveness, readiness,
metrics) and ``docs`` (Swagger UI and ReDoc, served from local files). ``create_app`` includes
them."""
