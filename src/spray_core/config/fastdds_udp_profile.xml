<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile for a graph spread over several computers (Fast DDS 2.14, ROS 2 Jazzy rmw_fastrtps_cpp):
  UDPv4 only, no shared memory. docs/MULTI_HOST.md says when to use it and with which settings:

    FASTRTPS_DEFAULT_PROFILES_FILE=<this file>    ROS_DOMAIN_ID=<the same on every computer>
    launcher settings: discovery_range=SUBNET, static_peers=[<the other computers' addresses>]
      (the launcher sets every node's ROS_AUTOMATIC_DISCOVERY_RANGE and ROS_STATIC_PEERS from them; not LOCALHOST:
      rmw_fastrtps then adds its own SHM + UDP transports to this file's)

  The shipped profile (fastdds_profile.xml: SHM + UDPv4, with the same socket buffers and peers range as below) is
  right for one computer and for a robot of several (SHM between processes of the same host, UDP to the others).
  This one is for what SHM cannot tell apart:
  processes that share /dev/shm but not a network, such as Linux network namespaces standing in for computers
  (spray_eval/multi_host.py), where Fast DDS' SHM transport would carry the frames between the "hosts" and bypass
  the network under test; and for measuring the graph as if every process were on another computer.

  - useBuiltinTransports=false: exactly the transport below (the builtin set would add SHM again).
  - maxInitialPeersRange 32: a peer of ROS_STATIC_PEERS is sent discovery announcements on the well-known unicast
    ports of participant ids 0..31 on that host (Fast DDS' default: 0..3, i.e. only the first four processes of
    each computer would be reached without multicast, and a robot computer runs up to seven; rmw_fastrtps uses 32
    for its own LOCALHOST transport too).
  - socket buffers 4 MiB: a 640x480 rgb8 hand frame (921,600 bytes) leaves as 15 UDP datagrams of up to 64 KB,
    each split into ~44 IP fragments on a 1500-byte MTU; a 1296x966 scene frame (3.76 MB) as 58 datagrams. The
    Linux default receive buffer (net.core.rmem_default, 208 KiB) holds about three datagrams, so a burst loses
    fragments and the reliable writer resends whole datagrams. The kernel clamps the request to net.core.rmem_max
    / wmem_max (4 MiB on this machine; raise them on a robot, docs/MULTI_HOST.md).
  - data sharing off on every writer and reader: it is a shared-memory delivery between processes that share
    /dev/shm (rmw_fastrtps does not enable it by default; said here so that no XML elsewhere can).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>spray_udpv4_only</transport_id>
        <type>UDPv4</type>
        <maxInitialPeersRange>32</maxInitialPeersRange>
        <sendBufferSize>4194304</sendBufferSize>
        <receiveBufferSize>4194304</receiveBufferSize>
      </transport_descriptor>
    </transport_descriptors>

    <participant profile_name="spray_udp_only_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>spray_udpv4_only</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>

    <data_writer profile_name="spray_udp_only_writer" is_default_profile="true">
      <qos>
        <data_sharing>
          <kind>OFF</kind>
        </data_sharing>
      </qos>
    </data_writer>

    <data_reader profile_name="spray_udp_only_reader" is_default_profile="true">
      <qos>
        <data_sharing>
          <kind>OFF</kind>
        </data_sharing>
      </qos>
    </data_reader>
  </profiles>
</dds>
