"""The live backend: one running session, its REST API, the rerun telemetry and the origin rule."""
