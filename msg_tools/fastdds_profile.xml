<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS settings of apc_controller's nodes (rmw_fastrtps, ROS 2 Jazzy: Fast DDS 2.14).
  Loaded through FASTRTPS_DEFAULT_PROFILES_FILE, which msg_tools.dds sets for every node of the
  package unless the environment already names a file. rmw_fastrtps then applies the ROS QoS of
  each topic (reliability, durability, history, depth) on top of this default.

  heartbeatPeriod: how often a reliable writer asks its readers what they miss (default 3 s).
  A reader that falls behind (a recorder starved of CPU) can lose a sample in the shared-memory
  transport; Fast DDS then holds every later sample of that writer back from it until the
  writer's next heartbeat brings the repair. Measured here (README, Reliability): a subscriber
  stopped for about 1.5 s got the held-back rest 2.6 s after it resumed with the default,
  0.2-0.25 s with 100 ms (python -m benchmarks.dds_repair). A writer that dies inside that window takes the held-back samples with
  it, and a repair that comes after a sample left the writer's history (1 s for the 1 kHz
  streams) cannot bring it back.

  leaseAnnouncement: how often a participant announces itself again after its first five
  announcements (100 ms apart; default period 3 s). Measured here (apc_bringup of a 1.2 s
  scenario, 3 runs each): the bringup saw the whole graph (every node, every match, the first
  messages recorded) 4.06-4.17 s after its start with the default, 1.65-1.82 s with 0.5 s, and
  1.73-1.85 s with 0.25 s: with five processes starting together, some participant or endpoint
  data waited for the next periodic announcement. The cost is one small discovery message per
  participant and peer every 0.5 s. Discovery stays where ROS_AUTOMATIC_DISCOVERY_RANGE puts it
  (rmw_fastrtps sets the transports; this profile names none).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="apc_controller_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>500000000</nanosec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="apc_controller_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>100000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
