<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS default profile of the formation_control processes (loaded through
  FASTRTPS_DEFAULT_PROFILES_FILE by nodes/common.py:use_fastdds_profile unless the
  user has set that variable; docs/design.md, "Process set-up").

  Only the reliable writers' timing changes; QoS (reliability, history, depth,
  durability) still comes from the code.  With Fast DDS's defaults every write to
  a reliable reader re-arms the nack-suppression timer (0 ms) and the periodic
  heartbeat, i.e. about 2.5 wake-ups of the event thread per message
  (measured: 87 -> 51 us of CPU per paced 1 kHz publish, event-thread wake-ups
  2.5 -> 0.02-0.1 per message).  With a 50 ms nack suppression and a 100 ms
  heartbeat the timers stay armed across consecutive writes.  Delivery stays
  reliable: a lost sample is still repaired, after at most 100 ms + 50 ms.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="formation_control_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
      <nackSupressionDuration><sec>0</sec><nanosec>50000000</nanosec></nackSupressionDuration>
    </times>
  </data_writer>
</profiles>
