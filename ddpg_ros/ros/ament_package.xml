<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<!-- Installed as share/ddpg_ros/package.xml by scripts/install_ament.sh. Not named
     package.xml in the tree: colcon would then take the folder for a package. -->
<package format="3">
  <name>ddpg_ros</name>
  <version>0.1.0</version>
  <description>DDPG deployed as a real-time ROS 2 control loop: sim_node, policy_node, launcher.</description>
  <maintainer email="maintainers@ddpg-ros.example.org">ddpg_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ddpg_ros_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
