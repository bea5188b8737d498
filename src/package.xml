<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>furuta_core</name>
  <version>0.1.0</version>
  <description>
    ROS-free core of the Furuta-pendulum friction-compensation stack: plant models,
    friction laws, compensators and observers, controller design, filters, sensor
    models, a closed-loop batch simulator and bag analysis maths. Never imports rclpy.
  </description>
  <maintainer email="furuta@example.com">Furuta stack maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- Optional: used only to locate share/ directories when installed by colcon. -->
  <exec_depend>ament_index_python</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
