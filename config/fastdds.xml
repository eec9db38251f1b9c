<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile of the EHS stack (FASTRTPS_DEFAULT_PROFILES_FILE).
  A node that crashes (SIGKILL, power loss) is dropped from the graph after its lease: 2 s here
  instead of Fast DDS's 20 s default. The actuator side counts the publishers of the command
  topic to refuse a second one; with the default lease a crashed, restarted controller would
  leave a ghost publisher for 20 s. `ehs up`, `ehs faults`, `ehs replay` and the tests set this
  file unless FASTRTPS_DEFAULT_PROFILES_FILE is set; on a robot, export it for every node.

  Reliable writers announce what they hold every 50 ms (Fast DDS's default: 3 s), so a reliable
  reader learns of a sample the transport dropped, and gets it again, within 50 ms. In lockstep
  the per-tick streams are reliable for the recorder (ehs_control/ros/contract.py, stream_qos),
  and the plant waits for the recorder's acknowledgement: with the default a single drop held
  the run for up to 3 s.

  Every endpoint listens on UDP over loopback only (defaultUnicastLocatorList), never on Fast
  DDS's shared-memory transport. A process killed while matched over shared memory leaves its
  port behind, and the next write that meets it waits in Fast DDS's port health check (1 s per
  attempt, up to two attempts) inside rmw's publish, which holds Python's GIL: the plant's
  10 kHz loop froze 2-3 s after a controller SIGKILL (1 to 2 kills in 40 in a bare two-process
  reproduction here, none of 40 with this list; README, Fault injection). UDP has no state
  shared with the peer process: a dead reader's datagrams are dropped by the kernel.
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST still adds the shared-memory transport, but with this
  list no endpoint of a participant using this file announces a shared-memory locator. On a
  robot whose nodes run on several hosts, put the host's own address in place of 127.0.0.1.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="ehs_participant" is_default_profile="true">
    <rtps>
      <defaultUnicastLocatorList>
        <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
      </defaultUnicastLocatorList>
      <builtin>
        <discovery_config>
          <leaseDuration><sec>2</sec></leaseDuration>
          <leaseAnnouncement><nanosec>500000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="ehs_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
