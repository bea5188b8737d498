<?xml version="1.0" encoding="UTF-8"?>
<!--
  fastdds_profiles.xml with one setting more, which furuta_ros.dds_profile chooses for a
  process whose environment says FASTDDS_BUILTIN_TRANSPORTS=UDPv4 and
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (furuta run's node processes, its own monitor,
  furuta bench's bare chain): the participant's user data locators are UDPv4 on 127.0.0.1.

  With a LOCALHOST range rmw_fastrtps replaces the builtin transports by a UDPv4 and a
  shared-memory transport of its own, so FASTDDS_BUILTIN_TRANSPORTS is ignored, and
  same-host peers exchanged their samples through shared memory (measured: the data
  arrived on the dds.shm.<port> thread). A dead peer's shared-memory port can block a
  sender (docs/safety.md); with the UDP locator alone no peer is offered a shared-memory
  one. Discovery already runs on UDP (rmw gives it a UDPv4 unicast locator).
  Keep the rest identical to fastdds_profiles.xml (tests/graph/test_dds_profile.py).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="furuta_default_participant" is_default_profile="true">
    <rtps>
      <defaultUnicastLocatorList>
        <locator>
          <udpv4>
            <address>127.0.0.1</address>
          </udpv4>
        </locator>
      </defaultUnicastLocatorList>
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
