"""Sample rigs and the procedural walk."""
