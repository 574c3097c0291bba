# The simulator's own instance channel.
{source: sensor}
