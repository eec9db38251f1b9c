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

  <!-- Every module the packages import, under its rosdep key (`rosdep install` installs
       them); a module without a key is named in a comment "pip: NAME" (and is in setup.py's
       install_requires or an extra). test/control/test_package_xml.py checks this list against the imports. -->
  <!-- ROS 2 packages (the jazzy distribution) -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <!-- `ros2 launch ehs_control ehs.launch.py` / ehs.launch.xml -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>launch_xml</exec_depend>
  <!-- the core, the offline engine, the figures, the progress bars -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- MCAP logs: pip: mcap (no rosdep key), its zstd: pip: zstandard -->
  <!-- the canopen402 driver: python-can and canopen; ehs drive-sim serves its bus with
       pip: python-can-remote (no rosdep key) -->
  <exec_depend>python3-can</exec_depend>
  <exec_depend>canopen-pip</exec_depend>
  <!-- ehs montecarlo / sweep write parquet: pandas, and pip: pyarrow -->
  <exec_depend>python3-pandas</exec_depend>
  <!-- optional, setup.py's extras: ehs view pip: foxglove-sdk; ehs tune pip: optuna; a Dask
       cluster pip: distributed -->

  <!-- the tests (and the driver conformance kit, ehs_control.driver.conformance); scipy is
       the plant test's independent integrator -->
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-scipy</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
