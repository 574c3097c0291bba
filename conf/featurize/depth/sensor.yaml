# The simulator's own depth channel (profiles set map_size).
{source: sensor}
