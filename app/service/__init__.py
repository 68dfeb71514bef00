"""The service: the FastAPI app, its settings and errors, the compose and front
services, the HTTP layer (api/) and the store (store/)."""
