<?xml version="1.0" encoding="UTF-8"?>
<!--
  The Fast DDS profile every node process of the stack loads (furuta_ros.dds_profile), unless
  the user names their own file in FASTRTPS_DEFAULT_PROFILES_FILE or has a
  DEFAULT_FASTRTPS_PROFILES.xml in the working directory.

  Only the reliable writers' heartbeat period changes (Fast DDS default: 3 s). A reliable
  reader asks for a lost sample only when a heartbeat comes; at 1 kHz a 2000-deep writer
  history (furuta_ros.qos.RELIABLE_DEPTH) has moved past the sample after 2 s, so with 3 s
  a loss could be final. rmw_fastrtps sets the ROS QoS (reliability, history, depth, ...)
  over this default profile and leaves its times alone.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="furuta_default_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>50000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
