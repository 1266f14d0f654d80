"""The live view: the graph's topics and parameters over the Foxglove WebSocket protocol."""
