# Settings of the node graph's traffic (not of the model). Measured effect: docs/graph.md.
# Each has a spec (type, unit, range, read-only) in servo_sil/ros/graph_settings.py: a setting
# added here needs one there, and the reverse.
/**:
  ros__parameters:
    clock_divider: 10   # the simulator publishes /clock every N control periods
    chunk: 10           # reference samples per /servo/reference message
    stream_chunk: 10    # samples per message of /servo/applied_effort and the controllers'
                        # internals (off the 1 kHz critical path; 1: a message every sample)
    lookahead: 50       # reference samples published ahead of /clock
    state_queue_depth: 1000  # states a controller queues; servo-sil run --clock realtime sets 1
    first_command_timeout: 10.0  # s: wait for the command of step 0 (start-up, both clock modes)
    lockstep_timeout: 0.5        # s: lockstep wall-time wait for each later command
    startup_timeout: 30.0        # s: wait for the expected graph before t = 0
    tick_spin: 0.0               # s: real time, the end of each wait for a tick is spent polling
    realtime_priority: 20        # SCHED_FIFO priority of the graph's node processes in real-time
                                 # runs, if the OS grants it (root or CAP_SYS_NICE); 0: normal
    # Loop health: the run's headline and exit status 3 (README "Faults and bad input" says how the
    # defaults were chosen: far above the normal runs measured, far below a fault's effect)
    stall_threshold: 0.05        # s: real time, a tick later than this is a stall of the loop
                                 # (command_timeout: what the watchdog of a separate layout
                                 # would not have let pass; a VM's 10-46 ms hiccups are not)
    stall_limit: 5.0             # %: real time, more stalled steps fail the run
    open_loop_limit: 1.0         # %: real time, more zero-torque (watchdog) steps fail the run
    missing_limit: 5.0           # %: real time, more commands missing fail the run
