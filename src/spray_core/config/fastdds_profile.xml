<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile of the spray stack (Fast DDS 2.14, ROS 2 Jazzy rmw_fastrtps_cpp). scripts/env.sh points
  FASTRTPS_DEFAULT_PROFILES_FILE at this file; it is also installed to share/spray_core/config/.

  Transports: shared memory between processes of this host, with a segment big enough for several 1296x966
  rgb8 scene frames (3.76 MB each) in flight at once (Fast DDS' default segment is 512 KB, smaller than one
  frame), plus UDPv4 for discovery and for other hosts. useBuiltinTransports=false so that exactly these two are
  used (the builtin set would add a second SHM transport with the default segment).
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (env.sh, and the launcher's default settings.discovery_range) still
  applies on top: rmw_fastrtps then drops the multicast discovery locators and adds 127.0.0.1 as an initial peer,
  whatever this file says (and, seen with rmw_fastrtps 8.4.3, transports of its own beside these). A robot of
  several computers runs with SUBNET and its peers (docs/MULTI_HOST.md).

  Not set here, on purpose:
  - Data sharing (zero copy) only works for bounded ("plain") types with loaned samples; sensor_msgs/Image is
    unbounded and rclpy does not loan, so images always go through the SHM transport; the default (AUTOMATIC)
    is harmless for the small bounded messages.
  - historyMemoryPolicy: rmw_fastrtps overrides it with PREALLOCATED_WITH_REALLOC (each history slot grows to
    the largest sample once) unless RMW_FASTRTPS_USE_QOS_FROM_XML=1, which we do not set; that policy suits
    fixed-size camera frames. The publication mode stays Jazzy's default (SYNCHRONOUS).
  Measured effect: scripts/bench_image_transport.py (shipped profile against Fast DDS defaults).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>spray_shm</transport_id>
        <type>SHM</type>
        <!-- 32 MiB: eight scene frames, or the scene and hand streams with headroom. The segment is a sparse
             file in /dev/shm: only the pages a publisher writes use memory. -->
        <segment_size>33554432</segment_size>
        <!-- buffer descriptors a listening port queues (default 512); a frame travels in many fragments -->
        <port_queue_capacity>1024</port_queue_capacity>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>spray_udpv4</transport_id>
        <type>UDPv4</type>
        <!-- other computers: a 921,600-byte hand frame is ~15 datagrams, a scene frame ~60; the kernel's default
             receive buffer dropped 10-14k datagrams a run between two hosts (resends: 1.3x the traffic, p99 2-2.7x
             one host's); 4 MiB dropped none (docs/MULTI_HOST.md) -->
        <sendBufferSize>4194304</sendBufferSize>
        <receiveBufferSize>4194304</receiveBufferSize>
        <!-- discovery reaches up to 32 participants per peer address (ROS_STATIC_PEERS), not the default 4 -->
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>

    <participant profile_name="spray_default_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>spray_shm</transport_id>
          <transport_id>spray_udpv4</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
