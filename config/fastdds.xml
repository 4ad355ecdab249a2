<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS for FADM's graphs. Use: export FASTRTPS_DEFAULT_PROFILES_FILE=<this file>; the
     experiment runner, the benchmarks and the tests do (fadm_core.graph.isolated_environment).
     - A larger shared-memory segment: a large table's cell_commands (72 bytes a cell) and a camera
       frame are more than the default 512 kB segment, and would go over UDP in fragments, with
       a much longer tail of latency (bench/large_table.py, bench/controller_latency.py).
     - Discovery on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) is sent to 32
       participant ids of a domain instead of Fast DDS's default 4: a HIL graph with ros2 launch
       and the ros2 tools beside it is more processes than that, and late ones were seen never to
       find some of the others.
     - A participant announces itself every quarter of a second instead of every 3 s. With
       discovery by unicast to those ids (LOCALHOST), a participant that starts late was often
       seen by the others at once but saw them only at their next announcement: a node, or a
       ros2 tool, then waited up to that period for the graph it joined. -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>shm_big</transport_id>
        <type>SHM</type>
        <segment_size>16777216</segment_size>
        <maxMessageSize>4194304</maxMessageSize>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>udp_local</transport_id>
        <type>UDPv4</type>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="fadm" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>shm_big</transport_id>
          <transport_id>udp_local</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <discovery_config>
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>250000000</nanosec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
