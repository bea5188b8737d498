<?xml version="1.0" encoding="UTF-8"?>
<!--
  The Fast DDS profile every node process of the stack loads (furuta_ros.dds_profile), unless
  the user names their own file in FASTRTPS_DEFAULT_PROFILES_FILE or has a
  DEFAULT_FASTRTPS_PROFILES.xml in the working directory.

  Two times change. The participants' announcement period (Fast DDS default: 3 s): over
  localhost discovery (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) a graph of six or more
  participants found some of the others only at the first periodic announcement, so
  a processes deployment of furuta run waited 3.8 s for discovery; with 0.5 s, 1.2-1.3 s
  (docs/recording.md). And the reliable writers' heartbeat period (default 3 s). A reliable
  reader asks for a lost sample only when a heartbeat comes; at 1 kHz a 2000-deep writer
  history (furuta_ros.qos.RELIABLE_DEPTH) has moved past the sample after 2 s, so with 3 s
  a loss could be final. rmw_fastrtps sets the ROS QoS (reliability, history, depth, ...)
  over this default profile and leaves its times alone.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="furuta_default_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement>
            <sec>0</sec>
            <nanosec>500000000</nanosec>
          </leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="furuta_default_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>50000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
