<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for a lockstep run over lossy links between hosts (README,
  "Robots on several machines"): select it with
  FASTRTPS_DEFAULT_PROFILES_FILE=<this file>.  For real time use
  fastdds_profile_links.xml instead.

  The timing of fastdds_profile_links.xml with a 3 ms heartbeat and nack
  suppression instead of 10 ms.  A lockstep step waits for every sample of the
  step, and the writer sends nothing more until the step is done, so a lost
  sample is noticed only at the writer's next periodic heartbeat: the repair
  takes about half a heartbeat period on average plus 1.5 round trips.

  The price: the heartbeats and their acknowledgements of every reliable writer
  while data flows, about three times those of fastdds_profile_links.xml (twice
  the frames on the links in all).  A lockstep run does not mind; a real-time
  run at 1 kHz on a machine whose cores are busy does (its robots fall behind
  and its formation error grows), hence two profiles.

  Participants: as in fastdds_profile.xml, the first announcements go on for
  3 s, so a process that comes up late on a busy host is still discovered
  within 100 ms of its start, not at the next 3 s announcement.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="formation_control_links_lockstep_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <initialAnnouncements>
            <count>30</count>
            <period><sec>0</sec><nanosec>100000000</nanosec></period>
          </initialAnnouncements>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="formation_control_links_lockstep_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>3000000</nanosec></heartbeatPeriod>
      <nackResponseDelay><sec>0</sec><nanosec>0</nanosec></nackResponseDelay>
      <nackSupressionDuration><sec>0</sec><nanosec>3000000</nanosec></nackSupressionDuration>
    </times>
  </data_writer>
  <data_reader profile_name="formation_control_links_lockstep_reader" is_default_profile="true">
    <times>
      <heartbeatResponseDelay><sec>0</sec><nanosec>0</nanosec></heartbeatResponseDelay>
    </times>
  </data_reader>
</profiles>
