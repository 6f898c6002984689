<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS default profile of the formation_control processes (loaded through
  FASTRTPS_DEFAULT_PROFILES_FILE by nodes/common.py:use_fastdds_profile unless the
  user has set that variable; docs/design.md, "Process set-up").

  Reliable writers: QoS (reliability, history, depth, durability) still comes from
  the code; only their timing changes.  With Fast DDS's defaults every write to
  a reliable reader re-arms the nack-suppression timer (0 ms) and the periodic
  heartbeat, i.e. about 2.5 wake-ups of the event thread per message.  With a
  50 ms nack suppression and a 100 ms heartbeat the timers stay armed across
  consecutive writes.  Delivery stays reliable: a lost sample is still repaired,
  after at most 100 ms + 50 ms.

  Participants: a run starts its processes together, and on busy cores their
  imports and node creation spread over a few seconds.  A participant announces
  itself 5 times, 100 ms apart (Fast DDS's default), then every 3 s; one that
  missed another's first announcements could wait up to 3 s for the next, and
  the run's start with it.  Here the first announcements go on for 3 s (30 at
  100 ms), which covers the start-up of a fleet on one host.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="formation_control_participant" is_default_profile="true">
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
  <data_writer profile_name="formation_control_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
      <nackSupressionDuration><sec>0</sec><nanosec>50000000</nanosec></nackSupressionDuration>
    </times>
  </data_writer>
</profiles>
