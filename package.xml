<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ehs_stack</name>
  <version>0.1.0</version>
  <description>
    ROS 2 control stack for an electro-hydrostatic pump-controlled rotary actuator: the OF-NBSMC
    output-feedback law and its baselines (ehs_control), a simulated plant and an offline engine
    that reproduces the seed paper (ehs_sim). Installs the ament resource markers of both
    ehs_control and ehs_sim so that `ros2 run ehs_control ...` and `ros2 run ehs_sim ...` resolve.
  </description>
  <maintainer email="ehs-stack@example.com">EHS stack maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- the canopen402 driver: python-can (rosdep python3-can) and canopen (pip) -->
  <exec_depend>python3-can</exec_depend>
  <exec_depend>python3-canopen-pip</exec_depend>
  <!-- ehs montecarlo / sweep write parquet (pandas; pyarrow from pip) -->
  <exec_depend>python3-pandas</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
