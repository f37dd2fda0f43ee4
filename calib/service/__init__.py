"""The calibration service: the HTTP API, its jobs, registry, capture store, tokens and history, the dashboard,
and a client.

Nothing here is imported by ``import calib`` (the client is named lazily): the package's modules import FastAPI,
SQLAlchemy or httpx themselves."""
