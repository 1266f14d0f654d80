# The live view (servo-sil live, servo-sil run --live): a Foxglove WebSocket server. docs/live.md.
/**:
  ros__parameters:
    port: 8765              # TCP port (0: any free port, written to the ready file)
    address: 127.0.0.1      # bind address; anything but loopback is served with a warning
    max_rate: 100.0         # Hz: at most this many messages per topic and second (0: all)
    discovery_period: 0.5   # s: how often new topics and nodes are looked for
    parameter_timeout: 2.0  # s: wait for a node's parameter services
    niceness: 19            # the bridge process runs at this nice level (19: lowest priority), set
                            # before rclpy starts its threads: on a busy machine it yields the CPU
