"""Robot models (MJCF written by server.engine.robots from the published facts)."""
