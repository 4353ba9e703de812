"""``coopsar demo``: the ground station, SITL vehicles and onboard agents as real processes, one mission report."""
