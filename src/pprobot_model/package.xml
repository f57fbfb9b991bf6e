<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pprobot_model</name>
  <version>0.1.0</version>
  <description>ROS-free core of pprobot: kinematics, dynamics, camera, visual PID law, stability check, offline experiment and metrics of a redundant planar 3-RRR parallel robot.</description>
  <maintainer email="pprobot@example.com">pprobot developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
