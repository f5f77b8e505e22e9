<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile for large images between processes on one host.

  Fast DDS's default shared-memory segment is about 0.5 MB, and it is the sending process's
  segment that carries the frames: a 600 x 600 bgr8 image (1 MB) sent best effort does not fit,
  and the frame is lost. This profile gives every participant of the process a 64 MB segment
  (room for ten 1920 x 1080 bgr8 frames) and keeps UDP for other hosts.

  Use it in every process that PUBLISHES large images (the camera driver, and labcl_node for its
  debug image):
    export FASTRTPS_DEFAULT_PROFILES_FILE=/path/to/fastdds_large_shm.xml   # Fast DDS 2.x (Jazzy)
    export FASTDDS_DEFAULT_PROFILES_FILE=/path/to/fastdds_large_shm.xml    # Fast DDS 3.x
    export RMW_FASTRTPS_USE_QOS_FROM_XML=0   # keep the QoS set in code; only the transport changes
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>labcl_large_shm</transport_id>
      <type>SHM</type>
      <segment_size>67108864</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>labcl_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>

  <participant profile_name="labcl_large_shm_participant" is_default_profile="true">
    <rtps>
      <useBuiltinTransports>false</useBuiltinTransports>
      <userTransports>
        <transport_id>labcl_large_shm</transport_id>
        <transport_id>labcl_udp</transport_id>
      </userTransports>
    </rtps>
  </participant>
</profiles>
