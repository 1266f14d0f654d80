"""rclpy glue shared by every node of the graph: parameters, QoS, messages, process main()."""
