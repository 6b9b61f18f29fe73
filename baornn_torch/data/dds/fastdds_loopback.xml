<?xml version="1.0" encoding="UTF-8"?>
<!-- A Fast DDS profile for the ROS 2 side (rmw_fastrtps_cpp) that keeps it on this machine's loopback
     interface, for a robot driver and baornn-ros on one computer:
       export FASTRTPS_DEFAULT_PROFILES_FILE=/path/to/fastdds_loopback.xml
     UDP on 127.0.0.1 only (no shared memory, no multicast), and discovery by unicast to the first 32
     participants' ports at 127.0.0.1, as ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST does. Not needed for
     baornn-ros to find the driver (it finds Fast DDS either way); it keeps the driver's own traffic off the
     network. -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="baornn_loopback" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>udp_loopback</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <initialPeersList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
