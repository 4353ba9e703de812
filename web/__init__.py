"""The FastAPI app: REST and websocket endpoints, operator auth, the viser scene."""
