<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>furuta_bringup</name>
  <version>0.1.0</version>
  <description>
    Parameter files, launch-free bringup (furuta run), recorder node, composed graph and analysis/identification commands (furuta bench: furuta_bench).
  </description>
  <maintainer email="furuta@example.com">Furuta stack maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>furuta_core</exec_depend>
  <exec_depend>furuta_ros</exec_depend>
  <exec_depend>furuta_control</exec_depend>
  <exec_depend>furuta_sim</exec_depend>
  <exec_depend>furuta_friction</exec_depend>
  <exec_depend>furuta_hw</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- pip only (requirements.txt), no rosdep keys: rosbags, mcap, mcap-ros2-support,
       foxglove-sdk (the viewer node) -->
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
