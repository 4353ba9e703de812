"""The operator's 3-D scene (viser): arena, waypoint graph editor, UAVs, clouds, maps."""
