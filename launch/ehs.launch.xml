<!--
  The EHS stack with ros2 launch, in XML: the same arguments as ehs.launch.py, which it
  includes (the wall-clock start time and the driver choice need Python).
    ros2 launch ehs_control ehs.launch.xml law:=pid mode:=wall
-->
<launch>
  <arg name="law" default="ofnbsmc" description="control law: ofnbsmc, pid, eso-bsmc, dual-eso-bsmc, model-bsc"/>
  <arg name="mode" default="sim" description="sim = lockstep on simulated time; wall = real time"/>
  <arg name="trajectory" default="low" description="reference: low, high, multisine, p2p"/>
  <arg name="duration" default="5.0" description="run length [s]"/>
  <arg name="driver" default="topic" description="topic = plant node over DDS; a driver plugin (sim) = in-process"/>
  <arg name="record" default="" description="MCAP path to record to ('' = none)"/>
  <arg name="namespace" default="" description="namespace of every node"/>
  <arg name="params_file" default="" description="parameter file (default: the installed config/ehs.yaml)"/>
  <arg name="arm" default="true" description="the actuator side starts armed"/>
  <include file="$(find-pkg-share ehs_control)/launch/ehs.launch.py">
    <arg name="law" value="$(var law)"/>
    <arg name="mode" value="$(var mode)"/>
    <arg name="trajectory" value="$(var trajectory)"/>
    <arg name="duration" value="$(var duration)"/>
    <arg name="driver" value="$(var driver)"/>
    <arg name="record" value="$(var record)"/>
    <arg name="namespace" value="$(var namespace)"/>
    <arg name="params_file" value="$(var params_file)"/>
    <arg name="arm" value="$(var arm)"/>
  </include>
</launch>
