"""The live view: a running rig's topics served to the Foxglove app over its WebSocket protocol."""
