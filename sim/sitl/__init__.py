"""The MAVLink SITL vehicle: a PX4-like autopilot over the simulator's dynamics and sensors."""
