<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pms_sim</name>
  <version>0.1.0</version>
  <description>Model and time-stepping simulator of the Feedback 33-927 PMS DC servo (ROS-free).</description>
  <maintainer email="pms-toolkit@example.org">PMS servo toolkit maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- pip: control (no rosdep key; pinned in requirements.txt, see README) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
