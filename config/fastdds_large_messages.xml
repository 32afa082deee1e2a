<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile for radar_lidar_loc: a radar scan is a 1.5 MB message. The default shared-memory
     segment (0.5 MB) is too small for it, so scans would go over fragmented UDP, where best-effort
     sensor QoS loses them under load. This profile gives shared memory a segment that holds
     several scans and keeps UDP as the fallback. Select it with
     FASTRTPS_DEFAULT_PROFILES_FILE=<share>/radar_lidar_loc/config/fastdds_large_messages.xml -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>rll_shm</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
      <maxMessageSize>4194304</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>rll_udp</transport_id>
      <type>UDPv4</type>
      <sendBufferSize>8388608</sendBufferSize>
      <receiveBufferSize>8388608</receiveBufferSize>
      <!-- loopback only, like ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST -->
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="rll_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>rll_shm</transport_id>
        <transport_id>rll_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
