# Regions from the simulator's instance channel (profiles choose the backbone).
{source: sensor}
