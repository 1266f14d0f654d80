<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile of every node of the graph (set by servo-sil run through
     FASTRTPS_DEFAULT_PROFILES_FILE / FASTDDS_DEFAULT_PROFILES_FILE).
     Writers heartbeat every 100 ms instead of Fast DDS's default 3 s: a reader that was starved of
     CPU for a moment (the recorder on a loaded 2-core machine) gets the samples it missed re-sent
     while they are still in the writer's history, so a bag loses nothing. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <publisher profile_name="servo_sil_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
    </times>
  </publisher>
</profiles>
