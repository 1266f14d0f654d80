<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile of every node of the graph (servo_sil.network.dds sets
     FASTRTPS_DEFAULT_PROFILES_FILE / FASTDDS_DEFAULT_PROFILES_FILE to it).

     Participant (the loopback default): shared memory, plus UDPv4 on 127.0.0.1 only; discovery by
     unicast to 127.0.0.1 (participant ids 0-31 probed, as rmw_fastrtps does for LOCALHOST), no
     multicast. Every socket of the graph is then bound to loopback. It applies with
     ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT only: with LOCALHOST or SUBNET rmw_fastrtps adds
     transports of its own. The multi-host options (discovery range SUBNET, static peers)
     use a copy of this file without the participant and transport parts.

     Writers heartbeat every 100 ms instead of Fast DDS's default 3 s: a reader that was starved of
     CPU for a moment (the recorder on a loaded 2-core machine) gets the samples it missed re-sent
     while they are still in the writer's history, so a bag loses nothing. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>servo_sil_shm</transport_id>
      <type>SHM</type>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>servo_sil_loopback_udp</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
      <maxInitialPeersRange>32</maxInitialPeersRange>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="servo_sil_loopback" is_default_profile="true">
    <rtps>
      <useBuiltinTransports>false</useBuiltinTransports>
      <userTransports>
        <transport_id>servo_sil_shm</transport_id>
        <transport_id>servo_sil_loopback_udp</transport_id>
      </userTransports>
      <builtin>
        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </initialPeersList>
      </builtin>
      <defaultUnicastLocatorList>
        <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
      </defaultUnicastLocatorList>
    </rtps>
  </participant>
  <publisher profile_name="servo_sil_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
    </times>
  </publisher>
</profiles>
