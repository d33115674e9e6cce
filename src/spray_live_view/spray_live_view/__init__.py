"""The live view of the spray graph over the Foxglove WebSocket protocol (live_view_node.py), read-only."""
