<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The Fast DDS participant profile pick-console's ROS 2 processes use by default (ros.launch.default_discovery
  points FASTDDS_DEFAULT_PROFILES_FILE here unless it is already set).

  Why: with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, rmw_fastrtps keeps to UDP on loopback, and a 640x480
  camera (a 0.9 MB image and a 1.2 MB depth image, 15 times a second) is cut into UDP datagrams: when the
  receiving socket's buffer fills, fragments are lost, whole frames with them, and the rest arrive in bursts
  after the reliable protocol's repairs. Shared memory carries each image in one piece. Both transports
  stay on this machine: shared memory, and UDP bound to 127.0.0.1 only (discovery and anything that
  cannot use shared memory).
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>pick_console_shm</transport_id>
        <type>SHM</type>
        <!-- room for a few whole 640x480 frames (rgb8 + 32FC1 depth) per segment -->
        <segment_size>16777216</segment_size>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>pick_console_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="pick_console_localhost" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>pick_console_shm</transport_id>
          <transport_id>pick_console_udp_loopback</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
