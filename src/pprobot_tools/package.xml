<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pprobot_tools</name>
  <version>0.1.0</version>
  <description>The pprobot command: offline experiment, gain check, bag record/play/report/export.</description>
  <maintainer email="pprobot@example.com">pprobot developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>pprobot_model</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- pprobot export: the tracker for the images, tables, progress (pyarrow: pip, requirements.lock) -->
  <exec_depend>pprobot_vision</exec_depend>
  <exec_depend>python3-pandas</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
