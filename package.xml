<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>servo_sil</name>
  <version>0.1.0</version>
  <description>Software-in-the-loop graph of a DC servo actuator with Stribeck friction under classical and adaptive sliding mode control.</description>
  <maintainer email="maintainers@servo-sil.invalid">servo_sil maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every dependency of pyproject.toml with its rosdep key (test/test_dependencies.py checks
       both against the imports). PyPI-only packages without a rosdep key are named in a
       comment: on a Jazzy install, pip installs them (docs: README, Development). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rmw_fastrtps_cpp</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rosidl_parser</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-typing-extensions</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- mcap (PyPI): no rosdep key; pip install mcap -->
  <!-- zstandard (PyPI): no rosdep key; pip install zstandard (mcap brings it too) -->
  <!-- lz4 (PyPI): no rosdep key; pip install lz4 (mcap brings it too) -->
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- The live view (extra "live"): foxglove-sdk (PyPI) has no rosdep key; pip install foxglove-sdk -->
  <exec_depend>python3-websockets</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-pytest-xdist</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-packaging</test_depend>
  <test_depend>mcap-ros2-support</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
