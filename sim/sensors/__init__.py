"""Sensor models, ray-cast against the scenario geometry and batched across UAVs and envs."""
