<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The Fast DDS profile the bringup gives every node (FASTRTPS_DEFAULT_PROFILES_FILE, unless the
  environment already names one). Only one thing differs from Fast DDS's defaults:

  The writers' heartbeat period. A reliable writer learns that a reader missed a sample
  (a full shared-memory port or socket buffer on a loaded machine) only from the reader's
  answer to a heartbeat. The default period is 3 s, but a sample topic's history (keep-last
  1000) holds 1 s at 1 kHz: a sample dropped in transport was already overwritten when the
  repair request came, and lost for good (the README fault table). At 50 ms it is
  repaired within about 60 ms. ROS QoS (history, depth, reliability, durability) still comes
  from the code.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <data_writer profile_name="gluepump_default_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>50000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
