<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The Fast DDS profile the bringup gives every node on one host (ROS_AUTOMATIC_DISCOVERY_RANGE
  LOCALHOST, unless the environment already names a profile). The bringup then starts the nodes
  with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT, so that this profile, and not rmw_fastrtps's
  LOCALHOST set-up, decides the transports. Two things differ from that set-up:

  1. UDPv4 only, no shared memory. With LOCALHOST, rmw_fastrtps always adds Fast DDS's
     shared-memory transport. A reader process that stops (SIGSTOP, a debugger, swapped out) or
     dies with its port open leaves that port without a live listener; the port's watchdog marks
     it broken, and the next writer to that port re-opens it and runs a health check that waits
     healthy_check_timeout_ms (1 s, not settable from ROS) inside the writer's publish call, once
     per stopped reader. The plant's sample loop froze 2.0 s that way with the controller and the
     recorder stopped (issue 15; ci runs of 2026-12-15). Over UDP a stopped reader's socket
     buffer fills and the kernel drops what does not fit; reliability repairs it from the
     writer's history when the reader runs again, and no send ever waits for a reader.
     Discovery is what LOCALHOST does: no multicast, unicast announcements to this host's
     participant ports (127.0.0.1, 32 participants), so a stock `ros2 topic echo` with
     ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST still sees the line. Each socket asks the kernel
     for a 4 MiB receive buffer (the kernel caps it at net.core.rmem_max; 4 MiB on the
     project's machines): the default 208 KiB holds about 160 small datagrams, 25 ms of the
     recorder's 7 topics at 1 kHz, and the 60 s 1 kHz record test lost 9900 messages with it
     on a loaded machine (0 with 4 MiB, as with shared memory).
  2. The writers' heartbeat period. A reliable writer learns that a reader missed a sample
     (a full socket buffer on a loaded machine) only from the reader's answer to a heartbeat.
     The default period is 3 s, but a sample topic's history (keep-last 1000) holds 1 s at
     1 kHz: a sample dropped in transport was already overwritten when the repair request came,
     and lost for good (the README fault table). At 50 ms it is repaired within about 60 ms.
  3. The participants' initial announcements: 30 at 100 ms (3 s) instead of Fast DDS's 5 (0.5 s).
     The bringup starts its six node processes together on two cores, and a node still importing
     Python missed its peers' five announcements; as far as the timings show, the two then met
     at the next periodic one, 3 s later. `python -m gluepump_bringup.run --scenario case2-sine
     --duration 0.5 --json --no-report` took 10.2-11.9 s from the command to its exit with 5 and
     6.9-9.4 s with 30 (five runs each, the last two alternating, 2026-12-23).

  ROS QoS (history, depth, reliability, durability) still comes from the code.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>gluepump_udp_localhost</transport_id>
        <type>UDPv4</type>
        <maxInitialPeersRange>32</maxInitialPeersRange>
        <non_blocking_send>true</non_blocking_send>
        <receiveBufferSize>4194304</receiveBufferSize>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="gluepump_localhost_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>30</count>
              <period><nanosec>100000000</nanosec></period>
            </initialAnnouncements>
          </discovery_config>
          <metatrafficUnicastLocatorList>
            <locator><udpv4/></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
        <userTransports>
          <transport_id>gluepump_udp_localhost</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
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
