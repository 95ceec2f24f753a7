<?xml version="1.0" encoding="UTF-8"?>
<!-- The DDS transport of every tdcr node on a localhost graph (tdcr_core/node_main.py loads it):
     what rmw_fastrtps configures for ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (discovery by
     unicast to 127.0.0.1 only, no multicast, up to 32 participants on this host), without the
     shared-memory transport. A process killed while it holds a shared-memory port can block a
     writer in another process for up to the port health check (1 s) per port; rclpy keeps the
     GIL while it publishes, so that stalled the driver's tick thread for a second. UDP loopback
     sockets belong to the kernel: a killed reader costs a writer nothing. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>tdcr_udp</transport_id>
        <type>UDPv4</type>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="tdcr_localhost_udp" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>tdcr_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <!-- A unicast locator keeps Fast DDS from listening on the multicast group. -->
          <metatrafficUnicastLocatorList>
            <locator><udpv4/></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
