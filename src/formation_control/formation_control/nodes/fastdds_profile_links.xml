<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for lossy links between hosts (README, "Robots on several
  machines"): select it with FASTRTPS_DEFAULT_PROFILES_FILE=<this file>; the
  default profile, fastdds_profile.xml, is tuned for one host.

  Only timing changes (the reliable writers' and readers', and the participant's
  first announcements); QoS still comes from the code.  A lockstep step waits for
  every sample of the step, and a reader learns that a sample was lost only from
  the writer's next heartbeat; the
  writer then ignores the reader's NACK until the sample's nack-suppression
  time has passed.  So a lost sample costs about one heartbeat period plus the
  nack suppression plus the response delays plus 1.5 round trips.  Here both
  periods are 10 ms and both response delays 0 (Fast DDS's defaults are 5 ms
  for the reader's heartbeat response and the writer's NACK response).

  The price: each of these timers fires about every 10 ms while data flows,
  instead of every 50-100 ms with the default profile, i.e. more wake-ups of the
  Fast DDS event thread per message on one host; that is why this is not the
  default.

  Participants: as in fastdds_profile.xml, the first announcements go on for
  3 s, so a process that comes up late on a busy host is still discovered
  within 100 ms of its start, not at the next 3 s announcement.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="formation_control_links_participant" is_default_profile="true">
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
  <data_writer profile_name="formation_control_links_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>10000000</nanosec></heartbeatPeriod>
      <nackResponseDelay><sec>0</sec><nanosec>0</nanosec></nackResponseDelay>
      <nackSupressionDuration><sec>0</sec><nanosec>10000000</nanosec></nackSupressionDuration>
    </times>
  </data_writer>
  <data_reader profile_name="formation_control_links_reader" is_default_profile="true">
    <times>
      <heartbeatResponseDelay><sec>0</sec><nanosec>0</nanosec></heartbeatResponseDelay>
    </times>
  </data_reader>
</profiles>
