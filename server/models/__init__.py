"""Robot models (MJCF written by server.robots from the published facts)."""
