"""The world stand-in: dynamics, sensors, gymnasium envs, MAVLink SITL vehicle."""
