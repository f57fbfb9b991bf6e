<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of the rig's processes over UDP on the loopback interface only, without
  shared memory: `scripts/run_graph.sh --udp` and `bench/graph.py --udp` use it, with
      export FASTRTPS_DEFAULT_PROFILES_FILE=$PWD/config/fastdds-udp.xml
      export ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET
  in every process of the graph.  SUBNET, because with LOCALHOST rmw_fastrtps sets the
  participant's transports itself (UDP on the loopback and shared memory) over any profile; the
  one transport below, UDPv4 allowed on 127.0.0.1 only, keeps discovery and data on this host
  (measured: no packet out of eth0 during a run, no /dev/shm/fastrtps_* segment).

  Why: over shared memory a process killed with SIGKILL can stall its peers' sending for up to
  1 s (the lock of its port, which it may hold when it dies, is given up on after 1 s), and a
  node restarted after a SIGKILL can stay deaf to the others (README.md).  Beside two busy
  loops, bench/kill_loop.py saw the plant stop for 3.0 s at 2 of 120 kills of the controller
  over shared memory, at none of 120 with this profile; the graph took 0.80 cores with its
  recorder against 0.75 (bench/graph.py, 3 runs each, unloaded).

  Otherwise as config/fastdds.xml: discovery announcements every 0.25 s, heartbeats every 50 ms.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>pprobot_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="pprobot_participant_udp" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>pprobot_udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <discovery_config>
          <leaseAnnouncement>
            <sec>0</sec>
            <nanosec>250000000</nanosec>
          </leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="pprobot_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>50000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
