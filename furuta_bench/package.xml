<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>furuta_bench</name>
  <version>0.1.0</version>
  <description>
    The benchmark harness of furuta bench (the loop measured in realtime against a timer floor and the bare relay chain) and the relay_chain executable.
  </description>
  <maintainer email="furuta@example.com">Furuta stack maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>furuta_core</exec_depend>
  <exec_depend>furuta_ros</exec_depend>
  <exec_depend>furuta_hw</exec_depend>
  <exec_depend>furuta_bringup</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
