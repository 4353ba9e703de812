"""Onboard software: guidance, safety layer, altitude filter, autopilot and GCS link clients."""
