<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<!-- The ament_python package of ddpg_ros for colcon workspaces (built by setup.py beside it,
     from the code at the repository root); `make setup` installs this file as
     share/ddpg_ros/package.xml for pip installs. It lives in a folder of its own because
     colcon finds no package inside another: at the root it would hide msgs_schema/ddpg_ros_msgs/. -->
<package format="3">
  <name>ddpg_ros</name>
  <version>0.1.0</version>
  <description>DDPG deployed as a real-time ROS 2 control loop: sim_node, policy_node, launcher.</description>
  <maintainer email="maintainers@ddpg-ros.example.org">ddpg_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every ROS package the code imports or names as a message type (tests/test_package_xml.py
       checks it); the Python ones (torch, mujoco, ...) are pip's (pyproject.toml). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ddpg_ros_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
