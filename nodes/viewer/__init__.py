"""Live view: the running stack served to Foxglove over its WebSocket protocol."""
