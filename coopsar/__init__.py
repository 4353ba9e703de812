"""Shared core of coopsar: scenario schema, geometry, waypoint graph, frames, CLI."""
