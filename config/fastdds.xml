<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of the rig's processes (the default participant profile: every node, the
  recorder, the tools).  Use it with
      export FASTRTPS_DEFAULT_PROFILES_FILE=$PWD/config/fastdds.xml
  (scripts/run_graph.sh, the benchmarks and the tests set it unless it is already set).

  One change from Fast DDS's defaults: a participant repeats its discovery announcement every
  0.25 s instead of every 3 s.  A participant that starts after another (the recorder before the
  nodes, a node restarted in a running graph) is otherwise matched only at the older one's next
  periodic announcement: measured on the project's machine, the recorder received its first
  sample of every stream 2.2-2.7 s after the node started (4 runs), with this profile 0.02-0.13 s
  (3 runs).  The cost is a few hundred small discovery packets per second on the local host.

  And one for every writer: while a reliable writer has samples not yet acknowledged it sends a
  heartbeat every 50 ms instead of every 3 s.  A reader acknowledges (or asks for what it
  missed) only in answer to a heartbeat, so with the default a lockstep node's wait at its stop
  for its subscribers' acknowledgements (pprobot_interfaces.node_main.flush_publishers, the
  plant's drain, pprobot play's flush) took 2.9-3.0 s for one sample, and a sample a starved
  reader dropped came again only up to 3 s later; with this profile 0.055 s (5 samples each).
  Best-effort writers (the real-time streams) send no heartbeats.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="pprobot_participant" is_default_profile="true">
    <rtps>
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
