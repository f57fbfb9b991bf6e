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
</profiles>
