# Settings of the node graph's traffic (not of the model). Measured effect: docs/graph.md.
/**:
  ros__parameters:
    clock_divider: 10   # the simulator publishes /clock every N control periods
    chunk: 10           # reference samples per /servo/reference message
    lookahead: 50       # reference samples published ahead of /clock
    state_queue_depth: 1000  # states a controller queues; servo-sil run --clock realtime sets 1
