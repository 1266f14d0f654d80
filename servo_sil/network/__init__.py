"""Where the graph's traffic goes: DDS on loopback, Fast DDS shared memory, network namespaces
and a user-space delay line for the two-host bench."""
