"""Ground-station domain: allocation, missions, conflicts, mapping, persistence."""
